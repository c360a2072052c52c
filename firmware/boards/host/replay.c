/* Host test driver: replay an event stream through the C core, write its outputs.
 *
 * Built under AddressSanitizer and UndefinedBehaviorSanitizer by
 * delta4_env.app.emulation.firmware_build.sanitized_replay(); fed the same streams as the three MCUs
 * (delta4_env/app/emulation/replay.py), so its output must equal theirs byte for byte.
 *
 *   d4fw-replay EVENTS OUTPUT
 *
 * EVENTS: "D4EV", d4_config_t, d4_plant_t, then records: 'R' u32 now, u16 n, n bytes (received);
 *         'T' u32 now, i32[4] timer, u32 inputs (tick); 'P' u32 now (plant fault).
 * OUTPUT: per record: u32 n, the n bytes sent, f32[4] torque, u8 servo-on, u8 brake released.
 * Exit 0 on success, 2 on a malformed file, 3 when the configuration is refused.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../../core/d4_core.h"

static d4_core_t core; /* static: no dynamic memory, as on the target */
static uint8_t sent[1u << 20];
static uint32_t n_sent;
static uint8_t buf[65535];

static int get(FILE *f, void *p, size_t n) { return fread(p, 1, n, f) == n; }

static void take(void) { /* what the board would send after each call into the core */
    if (n_sent + core.tx_len <= sizeof sent) {
        memcpy(sent + n_sent, core.tx, core.tx_len);
        n_sent += core.tx_len;
    }
    d4_core_tx_clear(&core);
}

static void emit(FILE *out) {
    take();
    fwrite(&n_sent, 4, 1, out);
    fwrite(sent, 1, n_sent, out);
    fwrite(core.torque, 4, 4, out);
    uint8_t son = (uint8_t)d4_core_servo_on(&core), brake = (uint8_t)d4_core_brake_released(&core);
    fwrite(&son, 1, 1, out);
    fwrite(&brake, 1, 1, out);
    n_sent = 0;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: d4fw-replay EVENTS OUTPUT\n");
        return 2;
    }
    FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb");
    if (!in || !out) return 2;
    char magic[4];
    d4_config_t cfg;
    d4_plant_t plant;
    if (!get(in, magic, 4) || memcmp(magic, "D4EV", 4) != 0 || !get(in, &cfg, sizeof cfg) ||
        !get(in, &plant, sizeof plant))
        return 2;
    if (d4_core_init(&core, &cfg, &plant) != 0) return 3;
    int kind;
    while ((kind = fgetc(in)) != EOF) {
        uint32_t now;
        if (!get(in, &now, 4)) return 2;
        if (kind == 'R') {
            uint16_t n;
            if (!get(in, &n, 2) || !get(in, buf, n)) return 2;
            /* in pieces of at most 64 bytes, as d4_app_poll feeds the core */
            for (uint32_t k = 0; k < n; k += 64) {
                uint32_t m = n - k < 64 ? n - k : 64;
                d4_core_rx(&core, buf + k, m, now);
                take();
            }
        } else if (kind == 'T') {
            int32_t timer[4];
            uint32_t inputs;
            if (!get(in, timer, sizeof timer) || !get(in, &inputs, 4)) return 2;
            d4_core_tick(&core, now, timer, inputs);
        } else if (kind == 'P') {
            d4_core_plant_fault(&core, now);
        } else {
            return 2;
        }
        emit(out);
    }
    fclose(out);
    fclose(in);
    return 0;
}
