/* memcpy/memset/memmove without a C library: the freestanding Thumb builds have no string.h.
 * The compiler emits calls to these names; zig links its compiler_rt, which defines them. */
#ifndef D4_MEM_H
#define D4_MEM_H

#include <stddef.h>

#if defined(__STDC_HOSTED__) && __STDC_HOSTED__
#include <string.h>
#else
void *memcpy(void *dst, const void *src, size_t n);
void *memmove(void *dst, const void *src, size_t n);
void *memset(void *dst, int c, size_t n);
#endif

#endif
