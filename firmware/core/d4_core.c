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
    if (c->running && c->dry) f |= D4_FAULT_UNDERRUN_HOLD;
    if (c->rx_error) f |= D4_FAULT_RX_ERROR;
    if (c->ref_error) f |= D4_FAULT_REF_ERROR;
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

static void clear_buffer(d4_core_t *c) {
    for (unsigned k = 0; k < D4_REF_DEPTH; k++) c->ref[k].index = D4_REF_EMPTY;
    c->ref_end = 0;
    c->run_tick = 0;
    c->have_ref = 0;
}

static void zero_outputs(d4_core_t *c) { /* also ends a run: the law never outlives ENABLED */
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        c->torque[i] = 0.0f;
        c->residual[i] = 0.0f;
    }
    c->clamped = 0;
    c->armed = 0;
    c->recovery = 0;
    if (c->running) clear_buffer(c);
    c->running = 0;
    c->dry = 0;
    c->ramp = 0;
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
    clear_buffer(c);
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
    if (c->state == D4_STATE_ENABLED && c->running) { /* the law owns the outputs */
        send_state(c, D4_REPLY_REFUSED_STATE, now_us);
        return;
    }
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

/* ---- the on-board law (section 16) ----------------------------------------------------- */
static void on_law(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    if (c->state == D4_STATE_IDLE || (c->state == D4_STATE_ENABLED && c->running)) {
        reply = D4_REPLY_REFUSED_STATE;
    } else if (c->state == D4_STATE_FAULT || c->state == D4_STATE_ESTOP) {
        reply = D4_REPLY_REFUSED_FAULT;
    } else {
        d4_law_t law;
        law.law = f->payload[0];
        law.time_unit = d4_get_f32(f->payload + 1);
        law.boundary_layer = d4_get_f32(f->payload + 5);
        for (unsigned p = 0; p < 4; p++)
            for (unsigned j = 0; j < 4; j++) law.gain[p][j] = d4_get_f32(f->payload + 9 + 16 * p + 4 * j);
        if (d4_law_check(&law, c->cfg.full_scale_volts) != 0) {
            reply = D4_REPLY_BAD_VALUE; /* refused, nothing changed, no fault */
        } else {
            c->law = law;
            memset(&c->law_state, 0, sizeof c->law_state);
            clear_buffer(c);
        }
    }
    send_state(c, reply, now_us);
}

static int all_finite(const uint8_t *p, unsigned n) {
    for (unsigned k = 0; k < n; k++)
        if (!is_finite(d4_get_f32(p + 4 * k))) return 0;
    return 1;
}

static void on_reference(d4_core_t *c, const d4_frame_t *f) {
    uint32_t index = d4_get_u32(f->payload);
    uint32_t ahead = index - c->run_tick; /* wraps to a huge number for a late sample */
    if (c->state != D4_STATE_ENABLED || c->law.law == D4_LAW_NONE || ahead >= D4_REF_DEPTH ||
        !all_finite(f->payload + 4, 12)) {
        c->ref_error = 1;
        c->ref_rejected++;
        return;
    }
    d4_ref_t *r = &c->ref[index % D4_REF_DEPTH];
    r->index = index;
    for (unsigned i = 0; i < 4; i++) {
        r->q[i] = d4_get_f32(f->payload + 4 + 4 * i);
        r->dq[i] = d4_get_f32(f->payload + 20 + 4 * i);
        r->ddq[i] = d4_get_f32(f->payload + 36 + 4 * i);
    }
    if (index + 1u > c->ref_end) c->ref_end = index + 1u;
}

static void on_residual(d4_core_t *c, const d4_frame_t *f) {
    if (c->state != D4_STATE_ENABLED || c->law.law == D4_LAW_NONE || !all_finite(f->payload, 4)) {
        c->ref_error = 1;
        c->ref_rejected++;
        return;
    }
    const float lim = c->cfg.torque_limit;
    for (unsigned i = 0; i < 4; i++) {
        float t = d4_get_f32(f->payload + 4 * i);
        c->residual[i] = t > lim ? lim : (t < -lim ? -lim : t);
    }
}

static void on_run(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    uint8_t run = f->payload[0];
    uint16_t every = d4_get_u16(f->payload + 1), hold = d4_get_u16(f->payload + 3);
    uint16_t ramp = d4_get_u16(f->payload + 5);
    if (run == 0) {
        if (c->state == D4_STATE_ENABLED && c->running) {
            zero_outputs(c);
            clear_buffer(c);
        }
    } else if (c->state != D4_STATE_ENABLED) {
        reply = c->state == D4_STATE_FAULT || c->state == D4_STATE_ESTOP ? D4_REPLY_REFUSED_FAULT
                                                                          : D4_REPLY_REFUSED_STATE;
    } else if (c->running) {
        /* already running: nothing to do (a retransmitted RUN), like ENABLE when ENABLED */
    } else if (c->law.law == D4_LAW_NONE || c->ref[0].index != 0u) {
        reply = D4_REPLY_REFUSED_STATE; /* a run starts with a law and its first sample */
    } else if (run != 1 || every < 1 || ramp < 1) {
        reply = D4_REPLY_BAD_VALUE;
    } else {
        c->running = 1;
        c->armed = 0; /* no TORQUE stream: the buffer is the supervision */
        c->report_every = every;
        c->hold_periods = hold;
        c->ramp_periods = ramp;
        c->dry = c->ramp = 0;
        memset(&c->law_state, 0, sizeof c->law_state);
    }
    send_state(c, reply, now_us);
}

static void send_report(d4_core_t *c, uint32_t tick, uint32_t now_us) {
    uint8_t p[D4_LEN_REPORT];
    uint32_t left = c->ref_end > tick + 1u ? c->ref_end - (tick + 1u) : 0u; /* still buffered */
    d4_put_u32(p + 0, now_us);
    d4_put_u32(p + 4, tick);
    d4_put_u16(p + 8, (uint16_t)left);
    p[10] = c->state;
    d4_put_u32(p + 11, d4_core_flags(c));
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        d4_put_u32(p + 15 + 4 * i, (uint32_t)c->counts[i]);
        d4_put_f32(p + 31 + 4 * i, c->dq[i]);
        d4_put_f32(p + 47 + 4 * i, c->torque[i]);
    }
    c->ref_error = 0;
    queue(c, D4_MSG_REPORT, p, (uint8_t)D4_LEN_REPORT);
}

/* One tick of the run: take this tick's sample (or hold the last one), the law, the ramp. */
static void run_tick(d4_core_t *c, uint32_t now_us) {
    const d4_config_t *cfg = &c->cfg;
    const uint32_t tick = c->run_tick;
    d4_ref_t *r = &c->ref[tick % D4_REF_DEPTH];
    if (r->index == tick && c->ramp == 0) {
        c->last = *r;
        c->have_ref = 1;
        c->dry = 0;
    } else {
        c->dry++;
    }
    r->index = D4_REF_EMPTY;
    float factor = 1.0f;
    if (c->dry > c->hold_periods || !c->have_ref) {
        c->ramp++;
        if (c->ramp == 1) c->underruns++;
        if (c->ramp >= c->ramp_periods || !c->have_ref) {
            trip(c, D4_FAULT_BUFFER_UNDERRUN);
            return;
        }
        factor = 1.0f - (float)c->ramp / (float)c->ramp_periods;
    }
    float q[4], u[4];
    for (unsigned i = 0; i < 4; i++) q[i] = (float)c->counts[i] * cfg->resolution;
    d4_law_step(&c->law, &c->law_state, q, c->dq, c->last.q, c->last.dq, c->last.ddq, cfg->dt, u);
    const float lim = cfg->torque_limit, fsv = cfg->full_scale_volts;
    uint8_t clamped = 0;
    for (unsigned i = 0; i < 4; i++) {
        float v = u[i] > fsv ? fsv : (u[i] < -fsv ? -fsv : u[i]);
        float t = v * cfg->nm_per_volt + c->residual[i];
        if (t > lim) {
            t = lim;
            clamped = 1;
        } else if (t < -lim) {
            t = -lim;
            clamped = 1;
        }
        if ((c->recovery & (1u << i)) && ((c->counts[i] > cfg->hard_upper[i] && t > 0.0f) ||
                                          (c->counts[i] < cfg->hard_lower[i] && t < 0.0f)))
            t = 0.0f;
        c->torque[i] = t * factor;
    }
    c->clamped = clamped;
    if (tick % c->report_every == 0u) send_report(c, tick, now_us);
    c->run_tick = tick + 1u;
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
    case D4_MSG_LAW: on_law(c, f, now_us); break;
    case D4_MSG_REFERENCE: on_reference(c, f); break; /* not answered */
    case D4_MSG_RESIDUAL: on_residual(c, f); break;   /* not answered */
    case D4_MSG_RUN: on_run(c, f, now_us); break;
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
    if (c->state == D4_STATE_ENABLED && c->running) run_tick(c, now_us);
    /* at most one EVENT per tick, when the MCU changed its state or latched a flag itself */
    if (c->state != state0 || c->faults != faults0) send_state(c, D4_REPLY_EVENT, now_us);
}

void d4_core_plant_fault(d4_core_t *c, uint32_t now_us) {
    if (c->faults & D4_FAULT_PLANT) return;
    trip(c, D4_FAULT_PLANT);
    send_state(c, D4_REPLY_EVENT, now_us);
}
