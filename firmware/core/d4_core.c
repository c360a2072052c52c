/* The MCU state machine: docs/protocol.md sections 7-10 (each rule cites its section). */
#include "d4_core.h"

#include "d4_mem.h"

/* ---- helpers ------------------------------------------------------------------------------ */
static int is_finite(float x) {
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    return (u & 0x7F800000u) != 0x7F800000u;
}

static int seq_newer(uint16_t a, uint16_t b) { /* section 4: (u16)(a - b) in 1..32767 */
    uint16_t d = (uint16_t)(a - b);
    return d != 0 && d < 0x8000u;
}

static int32_t div_round(int64_t n, int64_t d) { /* round half away from zero, d > 0 */
    int64_t q = n >= 0 ? (n + d / 2) / d : -((-n + d / 2) / d);
    if (q > INT32_MAX) return INT32_MAX;
    if (q < INT32_MIN) return INT32_MIN;
    return (int32_t)q;
}

static void queue(d4_core_t *c, uint8_t type, const uint8_t *payload, uint8_t len) {
    if (c->tx_len + D4_OVERHEAD + len > D4_TX_MAX) {
        c->tx_overflows++;
        return;
    }
    c->tx_seq = (uint16_t)(c->tx_seq + 1u); /* the first frame after boot carries SEQ 1 */
    c->tx_len += d4_frame_encode(c->tx + c->tx_len, type, c->tx_seq, payload, len);
}

uint32_t d4_core_flags(const d4_core_t *c) {
    uint32_t f = c->faults;
    if (c->clamped) f |= D4_FAULT_TORQUE_CLAMPED;
    if (c->recovery) f |= D4_FAULT_LIMIT_RECOVERY;
    if (c->rx_error) f |= D4_FAULT_RX_ERROR;
    return f;
}

static void send_state(d4_core_t *c, uint8_t reply, uint32_t now_us) {
    uint8_t p[D4_LEN_STATE];
    d4_put_u32(p + 0, now_us);
    d4_put_u16(p + 4, c->last_rx_seq);
    p[6] = c->state;
    p[7] = reply;
    d4_put_u32(p + 8, d4_core_flags(c));
    d4_put_u16(p + 12, (uint16_t)c->rx_bad_frames);
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        d4_put_u32(p + 14 + 4 * i, (uint32_t)c->counts[i]);
        d4_put_f32(p + 30 + 4 * i, c->dq[i]);
        d4_put_f32(p + 46 + 4 * i, c->torque[i]);
    }
    c->rx_error = 0; /* RX_ERROR: a bad frame since the previous STATE or HELLO_ACK */
    if (reply == D4_REPLY_EVENT) c->events++;
    queue(c, D4_MSG_STATE, p, (uint8_t)D4_LEN_STATE);
}

static void zero_outputs(d4_core_t *c) {
    for (unsigned i = 0; i < D4_N_JOINTS; i++) c->torque[i] = 0.0f;
    c->clamped = 0;
    c->armed = 0;
    c->recovery = 0;
}

static void enter(d4_core_t *c, uint8_t state) { /* FAULT or ESTOP: outputs 0, SON off */
    zero_outputs(c);
    c->state = state;
}

/* Latch `bit`; from IDLE, DISABLED or ENABLED enter FAULT (section 8). */
static void trip(d4_core_t *c, uint32_t bit) {
    c->faults |= bit;
    if (c->state != D4_STATE_FAULT && c->state != D4_STATE_ESTOP) enter(c, D4_STATE_FAULT);
}

/* The state a cleared latch returns to: DISABLED inside a session, IDLE outside one. */
static uint8_t rest_state(const d4_core_t *c) {
    return c->session_open ? D4_STATE_DISABLED : D4_STATE_IDLE;
}

/* ---- init ------------------------------------------------------------------------------- */
int d4_core_init(d4_core_t *c, const d4_config_t *cfg) {
    memset(c, 0, sizeof *c);
    if (cfg->watchdog_periods < 1u || cfg->timer_counts_per_rev < 1u || cfg->encoder_bits > 30u)
        return -1;
    for (unsigned i = 0; i < D4_N_JOINTS; i++)
        if (cfg->enc_sign[i] != 1 && cfg->enc_sign[i] != -1) return -1;
    c->cfg = *cfg;
    d4_parser_init(&c->parser);
    c->state = D4_STATE_IDLE;
    return 0;
}

/* ---- host frames (section 5, checks in the order of section 8) ---------------------------- */
static void on_hello(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    const d4_config_t *cfg = &c->cfg;
    uint8_t reply = D4_REPLY_OK; /* mismatches checked in this order: version, hash, period */
    if (d4_get_u16(f->payload) != cfg->version) reply = D4_REPLY_VERSION_MISMATCH;
    else if (d4_get_u32(f->payload + 2) != cfg->schema_hash) reply = D4_REPLY_SCHEMA_MISMATCH;
    else if (d4_get_u32(f->payload + 6) != cfg->control_period_us)
        reply = D4_REPLY_PERIOD_MISMATCH;
    int latched = c->state == D4_STATE_FAULT || c->state == D4_STATE_ESTOP;
    if (reply == D4_REPLY_OK) {
        c->session_open = 1;
        c->seq_floor = f->seq;
        if (!latched) {
            zero_outputs(c);
            c->state = D4_STATE_DISABLED;
        }
    } else {
        c->session_open = 0; /* a refused HELLO ends the session: nothing enables without one */
        if (!latched) {
            zero_outputs(c);
            c->state = D4_STATE_IDLE;
        }
    }
    uint8_t p[D4_LEN_HELLO_ACK];
    d4_put_u16(p + 0, f->seq);
    d4_put_u16(p + 2, (uint16_t)cfg->version);
    d4_put_u32(p + 4, cfg->schema_hash);
    d4_put_u32(p + 8, cfg->control_period_us);
    d4_put_u16(p + 12, (uint16_t)cfg->watchdog_periods);
    p[14] = (uint8_t)D4_N_JOINTS;
    p[15] = (uint8_t)cfg->encoder_bits;
    p[16] = c->state;
    p[17] = reply;
    d4_put_f32(p + 18, cfg->torque_limit);
    d4_put_u32(p + 22, d4_core_flags(c));
    d4_put_u32(p + 26, now_us);
    c->rx_error = 0;
    queue(c, D4_MSG_HELLO_ACK, p, (uint8_t)D4_LEN_HELLO_ACK);
}

static uint32_t out_of_range(const d4_core_t *c) { /* joints beyond their hard limits, bit i */
    uint32_t m = 0;
    for (unsigned i = 0; i < D4_N_JOINTS; i++)
        if (c->counts[i] < c->cfg.hard_lower[i] || c->counts[i] > c->cfg.hard_upper[i])
            m |= 1u << i;
    return m;
}

static void on_enable(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    if (c->state == D4_STATE_DISABLED) {
        zero_outputs(c);
        c->state = D4_STATE_ENABLED;
        c->seq_floor = f->seq; /* TORQUEs sent before this ENABLE are stale */
        c->recovery = (uint8_t)out_of_range(c); /* section 8: limit recovery */
    } else if (c->state == D4_STATE_IDLE) {
        reply = D4_REPLY_REFUSED_STATE;
    } else if (c->state != D4_STATE_ENABLED) {
        reply = D4_REPLY_REFUSED_FAULT;
    }
    send_state(c, reply, now_us);
}

static void on_disable(d4_core_t *c, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    if (c->state == D4_STATE_ENABLED) {
        zero_outputs(c);
        c->state = D4_STATE_DISABLED;
    } else if (c->state == D4_STATE_FAULT) {
        /* acknowledge: clear every latched fault except an input still active */
        uint32_t still = (c->inputs >> 1 & 0xFu) << 8;
        if (c->inputs & D4_IN_ENCODER_ERROR) still |= D4_FAULT_ENCODER;
        c->faults = (c->faults & ~D4_LATCHED_FAULTS) | (c->faults & still);
        if (c->faults & D4_LATCHED_FAULTS) reply = D4_REPLY_REFUSED_FAULT;
        else c->state = rest_state(c);
    } else if (c->state == D4_STATE_ESTOP) {
        reply = D4_REPLY_REFUSED_FAULT;
    }
    send_state(c, reply, now_us);
}

static void on_torque(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    if (c->state != D4_STATE_ENABLED) {
        int idle = c->state == D4_STATE_IDLE || c->state == D4_STATE_DISABLED;
        send_state(c, idle ? D4_REPLY_REFUSED_STATE : D4_REPLY_REFUSED_FAULT, now_us);
        return;
    }
    if (!seq_newer(f->seq, c->seq_floor)) { /* stale before values: not even looked at */
        send_state(c, D4_REPLY_STALE_SEQ, now_us);
        return;
    }
    float tau[4];
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        tau[i] = d4_get_f32(f->payload + 4 * i);
        if (!is_finite(tau[i])) {
            trip(c, D4_FAULT_BAD_COMMAND); /* the reply reports it: no separate EVENT */
            send_state(c, D4_REPLY_BAD_VALUE, now_us);
            return;
        }
    }
    const float lim = c->cfg.torque_limit;
    uint8_t clamped = 0;
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        float t = tau[i];
        if (t > lim) {
            t = lim;
            clamped = 1;
        } else if (t < -lim) {
            t = -lim;
            clamped = 1;
        }
        if (c->recovery & (1u << i)) { /* only torque back into the range is output */
            if ((c->counts[i] > c->cfg.hard_upper[i] && t > 0.0f) ||
                (c->counts[i] < c->cfg.hard_lower[i] && t < 0.0f))
                t = 0.0f;
        }
        c->torque[i] = t;
    }
    c->clamped = clamped;
    c->seq_floor = f->seq;
    c->last_cmd_us = now_us;
    c->armed = 1;
    c->torque_commands++;
    send_state(c, D4_REPLY_OK, now_us);
}

static void on_estop(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    c->faults |= D4_FAULT_ESTOP_HOST;
    c->estop_reason = f->payload[0]; /* any value: logged, no other effect */
    enter(c, D4_STATE_ESTOP);
    send_state(c, D4_REPLY_OK, now_us);
}

static void on_estop_clear(d4_core_t *c, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    if (c->state == D4_STATE_ESTOP) {
        if (c->inputs & D4_IN_ESTOP) {
            reply = D4_REPLY_ESTOP_ACTIVE;
        } else {
            c->faults &= ~D4_ESTOP_FAULTS;
            c->state = (c->faults & D4_LATCHED_FAULTS) ? D4_STATE_FAULT : rest_state(c);
        }
    }
    send_state(c, reply, now_us);
}

static void on_frame(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    c->last_rx_seq = f->seq;
    c->frames_rx++;
    switch (f->type) {
    case D4_MSG_HELLO: on_hello(c, f, now_us); break;
    case D4_MSG_ENABLE: on_enable(c, f, now_us); break;
    case D4_MSG_DISABLE: on_disable(c, now_us); break;
    case D4_MSG_TORQUE: on_torque(c, f, now_us); break;
    case D4_MSG_HEARTBEAT: send_state(c, D4_REPLY_OK, now_us); break; /* never feeds the watchdog */
    case D4_MSG_ESTOP: on_estop(c, f, now_us); break;
    case D4_MSG_ESTOP_CLEAR: on_estop_clear(c, now_us); break;
    default: break; /* the parser accepts host types only */
    }
}

void d4_core_rx(d4_core_t *c, const uint8_t *data, uint32_t n, uint32_t now_us) {
    d4_frame_t f;
    for (uint32_t k = 0; k < n; k++) {
        d4_parser_push(&c->parser, data[k]);
        int ev;
        while ((ev = d4_parser_next(&c->parser, &f)) != D4_PARSE_NEED_MORE) {
            if (ev == D4_PARSE_BAD) {
                c->rx_bad_frames++;
                c->rx_error = 1;
            } else {
                on_frame(c, &f, now_us);
            }
        }
    }
}

/* ---- the 1 kHz tick (sections 7 and 9) ---------------------------------------------------- */
void d4_core_tick(d4_core_t *c, uint32_t now_us, const int32_t timer[4], uint32_t inputs) {
    const d4_config_t *cfg = &c->cfg;
    const uint8_t state0 = c->state;
    const uint32_t faults0 = c->faults;
    /* encoders: joint counts, wire counts, velocity as the difference over one tick */
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        int32_t j = (int32_t)((int64_t)cfg->enc_sign[i] * timer[i] + cfg->enc_offset[i]);
        c->counts[i] = div_round((int64_t)j * ((int64_t)1 << cfg->encoder_bits),
                                (int64_t)cfg->timer_counts_per_rev);
        int32_t step = (int32_t)((uint32_t)j - (uint32_t)c->prev_timer[i]); /* wrap-safe */
        float raw = c->have_sample ? (float)step * cfg->velocity_scale : 0.0f;
        if (cfg->velocity_alpha >= 1.0f) c->dq[i] = raw;
        else c->dq[i] = c->dq[i] + cfg->velocity_alpha * (raw - c->dq[i]);
        c->prev_timer[i] = j;
    }
    c->have_sample = 1;
    c->inputs = inputs;
    /* e-stop button: latched in any state, an EVENT even when already in ESTOP */
    if ((inputs & D4_IN_ESTOP) && !(c->faults & D4_FAULT_ESTOP_BUTTON)) {
        c->faults |= D4_FAULT_ESTOP_BUTTON;
        enter(c, D4_STATE_ESTOP);
    }
    /* drive alarms and encoder errors: latched in any state */
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        uint32_t bit = D4_FAULT_DRIVE_ALARM_1 << i;
        if ((inputs & (D4_IN_ALARM_1 << i)) && !(c->faults & bit)) trip(c, bit);
    }
    if ((inputs & D4_IN_ENCODER_ERROR) && !(c->faults & D4_FAULT_ENCODER))
        trip(c, D4_FAULT_ENCODER);
    /* limits guard the torque output: checked while ENABLED */
    if (c->state == D4_STATE_ENABLED) {
        uint32_t out = out_of_range(c);
        c->recovery &= (uint8_t)out; /* back inside: recovery over for that joint */
        if (out & ~(uint32_t)c->recovery) trip(c, D4_FAULT_JOINT_LIMIT);
    }
    if (c->state == D4_STATE_ENABLED) {
        for (unsigned i = 0; i < D4_N_JOINTS; i++) {
            float v = c->dq[i] < 0.0f ? -c->dq[i] : c->dq[i];
            if (v > cfg->hard_velocity) {
                trip(c, D4_FAULT_OVERSPEED);
                break;
            }
        }
    }
    if (c->state == D4_STATE_ENABLED && c->armed) {
        uint32_t age = now_us - c->last_cmd_us;
        if (age > cfg->watchdog_periods * cfg->control_period_us) {
            c->watchdog_trips++;
            c->watchdog_latency_us = age;
            trip(c, D4_FAULT_WATCHDOG);
        }
    }
    /* at most one EVENT per tick, when the MCU changed its state or latched a flag itself */
    if (c->state != state0 || c->faults != faults0) send_state(c, D4_REPLY_EVENT, now_us);
}

void d4_core_plant_fault(d4_core_t *c, uint32_t now_us) {
    if (c->faults & D4_FAULT_PLANT) return;
    trip(c, D4_FAULT_PLANT);
    send_state(c, D4_REPLY_EVENT, now_us);
}
