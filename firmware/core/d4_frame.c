/* Framing and the resyncing receiver (docs/protocol.md section 4). */
#include "d4_frame.h"

#include "d4_mem.h"

float d4_get_f32(const uint8_t *p) {
    uint32_t u = d4_get_u32(p);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

void d4_put_f32(uint8_t *p, float v) {
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    d4_put_u32(p, u);
}

int d4_host_payload_len(uint8_t type) {
    switch (type) {
    case D4_MSG_HELLO: return (int)D4_LEN_HELLO;
    case D4_MSG_ENABLE: return (int)D4_LEN_ENABLE;
    case D4_MSG_DISABLE: return (int)D4_LEN_DISABLE;
    case D4_MSG_TORQUE: return (int)D4_LEN_TORQUE;
    case D4_MSG_HEARTBEAT: return (int)D4_LEN_HEARTBEAT;
    case D4_MSG_ESTOP: return (int)D4_LEN_ESTOP;
    case D4_MSG_ESTOP_CLEAR: return (int)D4_LEN_ESTOP_CLEAR;
    case D4_MSG_LAW: return (int)D4_LEN_LAW;
    case D4_MSG_REFERENCE: return (int)D4_LEN_REFERENCE;
    case D4_MSG_RESIDUAL: return (int)D4_LEN_RESIDUAL;
    case D4_MSG_RUN: return (int)D4_LEN_RUN;
    default: return -1;
    }
}

uint32_t d4_frame_encode(uint8_t *out, uint8_t type, uint16_t seq, const uint8_t *payload,
                         uint8_t len) {
    out[0] = D4_SYNC0;
    out[1] = D4_SYNC1;
    out[2] = len;
    out[3] = type;
    d4_put_u16(out + 4, seq);
    if (len) memcpy(out + D4_HEADER_SIZE, payload, len);
    d4_put_u32(out + D4_HEADER_SIZE + len, d4_crc32(out + 2, 4u + len));
    return D4_OVERHEAD + len;
}

void d4_parser_init(d4_parser_t *p) { memset(p, 0, sizeof *p); }

static void drop(d4_parser_t *p, uint32_t k) {
    p->start += k;
    p->n -= k;
    if (p->n == 0) p->start = 0;
}

void d4_parser_push(d4_parser_t *p, uint8_t byte) {
    if (p->consume) {
        drop(p, p->consume);
        p->consume = 0;
    }
    if (p->start + p->n >= sizeof p->buf) { /* compact: the bytes held always fit */
        memmove(p->buf, p->buf + p->start, p->n);
        p->start = 0;
    }
    p->buf[p->start + p->n++] = byte;
}

int d4_parser_next(d4_parser_t *p, d4_frame_t *frame) {
    if (p->consume) {
        drop(p, p->consume);
        p->consume = 0;
    }
    for (;;) {
        const uint8_t *b = p->buf + p->start;
        /* 1. hunt for A5 5A: bytes before it are discarded */
        uint32_t skip = 0;
        while (skip < p->n && b[skip] != D4_SYNC0) skip++;
        if (skip) {
            p->bytes_skipped += skip;
            drop(p, skip);
            continue;
        }
        if (p->n < 2) return D4_PARSE_NEED_MORE;
        if (b[1] != D4_SYNC1) { /* a lone A5 */
            p->bytes_skipped += 1;
            drop(p, 1);
            continue;
        }
        if (p->n < D4_HEADER_SIZE) return D4_PARSE_NEED_MORE;
        /* 2. type and length checked before waiting for the payload */
        uint8_t len = b[2];
        int want = d4_host_payload_len(b[3]);
        if (want < 0 || (uint32_t)want != len) {
            p->header_errors++;
            drop(p, 1);
            return D4_PARSE_BAD;
        }
        /* 3. wait for payload and CRC */
        uint32_t size = D4_OVERHEAD + len;
        if (p->n < size) return D4_PARSE_NEED_MORE;
        if (d4_crc32(b + 2, 4u + len) != d4_get_u32(b + D4_HEADER_SIZE + len)) {
            p->crc_errors++;
            drop(p, 1);
            return D4_PARSE_BAD;
        }
        /* 4. deliver; continue right after its CRC on the next call */
        frame->type = b[3];
        frame->seq = d4_get_u16(b + 4);
        frame->len = len;
        frame->payload = b + D4_HEADER_SIZE;
        p->frames++;
        p->consume = size;
        return D4_PARSE_FRAME;
    }
}
