/* Startup of the Thumb mailbox image run under Unicorn (delta4_env/app/emulation/thumb.py).
 *
 * The runner reads the initial stack pointer and the reset vector from the vector table, runs
 * the reset handler until it reaches d4_thumb_idle (the .data copy, .bss clear and FPU enable
 * of a real reset), then calls d4_mb_init, d4_mb_poll and d4_mb_tick as functions. No
 * interrupts: the runner is the NVIC and the timer.
 */
#include <stdint.h>

#include "d4_mailbox.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

void d4_thumb_idle(void);
void d4_thumb_reset(void);
void d4_reset_entry(void) __attribute__((alias("d4_thumb_reset")));

__attribute__((noinline, used)) void d4_thumb_idle(void) {
    for (;;) __asm volatile("wfi");
}

void d4_thumb_reset(void) {
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20; /* CPACR: CP10, CP11 full access (FPU) */
    __asm volatile("dsb\n isb");
    d4_thumb_idle();
}

extern const uint32_t d4_mb_layout[8];

/* The initial stack pointer and the reset vector (the first two words of a Cortex-M vector
 * table), then what the runner calls: kept from --gc-sections by living in .isr_vector. */
__attribute__((section(".isr_vector"), used)) const void *const d4_vectors[9] = {
    &_estack,
    (const void *)d4_thumb_reset,
    (const void *)D4_MB_MAGIC,
    (const void *)&d4_mailbox,
    (const void *)d4_mb_init,
    (const void *)d4_mb_poll,
    (const void *)d4_mb_tick,
    (const void *)d4_mb_plant_fault,
    (const void *)d4_mb_layout,
};
