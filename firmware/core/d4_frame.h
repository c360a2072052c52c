/* Framing: CRC-32, little-endian field access, frame encoding and the resyncing receiver.
 * docs/protocol.md section 4. No dynamic memory; the parser holds at most one frame.
 */
#ifndef D4_FRAME_H
#define D4_FRAME_H

#include <stdint.h>

#include "d4_proto.h"

uint32_t d4_crc32(const uint8_t *p, uint32_t n);

/* Little-endian loads and stores at any alignment (never cast a byte pointer to a wider type). */
static inline uint16_t d4_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t d4_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
float d4_get_f32(const uint8_t *p);
static inline void d4_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void d4_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
void d4_put_f32(uint8_t *p, float v);

/* Payload length of a host -> MCU type, or -1 when the MCU does not accept the type. */
int d4_host_payload_len(uint8_t type);

/* Write SYNC, header, payload and CRC into out (D4_OVERHEAD + len bytes); returns the size. */
uint32_t d4_frame_encode(uint8_t *out, uint8_t type, uint16_t seq, const uint8_t *payload,
                         uint8_t len);

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t len;
    const uint8_t *payload; /* valid until the next d4_parser_push */
} d4_frame_t;

typedef struct {
    uint8_t buf[D4_MAX_FRAME];
    uint32_t start;         /* first unexamined byte in buf */
    uint32_t n;             /* bytes held from start */
    uint32_t consume;       /* size of the frame delivered last, dropped on the next call */
    uint32_t frames;        /* valid frames delivered */
    uint32_t crc_errors;    /* bad frames: CRC mismatch */
    uint32_t header_errors; /* bad frames: unknown type or wrong length */
    uint32_t bytes_skipped; /* bytes discarded while hunting for SYNC */
} d4_parser_t;

void d4_parser_init(d4_parser_t *p);

/* Append one byte. Call only after d4_parser_next returned D4_PARSE_NEED_MORE (or after init):
 * the parser then holds less than one frame, so the byte always fits. */
void d4_parser_push(d4_parser_t *p, uint8_t byte);

#define D4_PARSE_NEED_MORE 0
#define D4_PARSE_FRAME 1
#define D4_PARSE_BAD 2

/* The next event in the bytes held: a valid frame (its payload points into the parser and stays
 * valid until the next call), a bad frame detected, or D4_PARSE_NEED_MORE. Resynchronises byte by
 * byte: on a header or CRC error only the first SYNC byte is dropped and the hunt restarts right
 * after it (section 4, steps 1-4), so call it until it returns D4_PARSE_NEED_MORE. */
int d4_parser_next(d4_parser_t *p, d4_frame_t *frame);

#endif
