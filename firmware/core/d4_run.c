/* The law on the MCU: docs/protocol.md section 16 (LAW, REFERENCE, RESIDUAL, RUN, REPORT).
 *
 * Every sample is checked against the physics (range, velocity, acceleration, consistency
 * with its predecessor); the run starts at the current pose and takes over from the torque
 * output without a bump (a decaying offset); a tick without its sample holds the last pose;
 * past hold_periods, a tracking error past track_limit, the controlled stop (d4_stop.c).
 * The Python reference is delta4_env/app/emulation/mcu_run.py, operation for operation.
 */
#include "d4_core_int.h"

#include "d4_mem.h"

void d4_clear_buffer(d4_core_t *c) {
    for (unsigned k = 0; k < D4_REF_DEPTH; k++) c->ref[k].index = D4_REF_EMPTY;
    c->ref_end = 0;
    c->run_tick = 0;
    c->have_ref = 0;
    c->last.index = D4_REF_EMPTY;
    c->latest.index = D4_REF_EMPTY;
}

static void clear_residual(d4_core_t *c) {
    for (unsigned i = 0; i < 4; i++) c->residual[i] = c->res_cmd[i] = 0.0f;
    c->res_seen = 0;
}

void d4_on_law(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    if (c->state == D4_STATE_IDLE ||
        (c->state == D4_STATE_ENABLED && c->mode == D4_MODE_RUN)) {
        reply = D4_REPLY_REFUSED_STATE;
    } else if (c->state == D4_STATE_FAULT || c->state == D4_STATE_ESTOP) {
        reply = D4_REPLY_REFUSED_FAULT;
    } else {
        d4_law_t law;
        law.law = f->payload[0];
        law.time_unit = d4_get_f32(f->payload + 1);
        law.boundary_layer = d4_get_f32(f->payload + 5);
        law.residual_limit = d4_get_f32(f->payload + 9);
        for (unsigned p = 0; p < 4; p++)
            for (unsigned j = 0; j < 4; j++)
                law.gain[p][j] = d4_get_f32(f->payload + 13 + 16 * p + 4 * j);
        const d4_config_t *cfg = &c->cfg;
        d4_law_bounds_t b = {cfg->full_scale_volts, cfg->torque_limit, cfg->dt, cfg->law_kp_max,
                             cfg->law_kd_max};
        if (d4_law_check(&law, &b) != 0) {
            reply = D4_REPLY_BAD_VALUE; /* refused, nothing changed, no fault */
        } else {
            c->law = law;
            c->res_limit = law.residual_limit;
            memset(&c->law_state, 0, sizeof c->law_state);
            d4_clear_buffer(c);
            clear_residual(c);
        }
    }
    d4_send_state(c, reply, now_us);
}

static int all_finite(const uint8_t *p, unsigned n) {
    for (unsigned k = 0; k < n; k++)
        if (!d4_is_finite(d4_get_f32(p + 4 * k))) return 0;
    return 1;
}

/* Sample `index` if the MCU still holds it (in the buffer, or in use), else NULL. */
static const d4_ref_t *sample(const d4_core_t *c, uint32_t index) {
    const d4_ref_t *r = &c->ref[index % D4_REF_DEPTH];
    if (r->index == index) return r;
    if (c->last.index == index) return &c->last;
    return 0;
}

static int sample_ok(const d4_core_t *c, const d4_ref_t *s) {
    const d4_config_t *cfg = &c->cfg;
    const float k = 0.5f / cfg->stop_decel; /* the controlled stop's distance: dq |dq| / 2a */
    for (unsigned i = 0; i < 4; i++) {
        if (d4_absf(s->dq[i]) > cfg->ref_velocity || d4_absf(s->ddq[i]) > cfg->ref_accel) return 0;
        const float end = s->q[i] + s->dq[i] * d4_absf(s->dq[i]) * k; /* where a stop ends */
        if (!(s->q[i] >= cfg->ref_lower && s->q[i] <= cfg->ref_upper && end >= cfg->ref_lower &&
              end <= cfg->ref_upper))
            return 0;
    }
    const d4_ref_t *p;
    uint32_t gap = 1u;
    if (c->latest.index != D4_REF_EMPTY && c->latest.index < s->index) { /* across refusals */
        p = &c->latest;
        gap = s->index - c->latest.index;
    } else {
        p = s->index > 0u ? sample(c, s->index - 1u) : 0;
    }
    if (p) {
        const float h = 0.5f * cfg->dt * (float)gap;
        for (unsigned i = 0; i < 4; i++) {
            float d = (s->q[i] - p->q[i]) - (s->dq[i] + p->dq[i]) * h;
            if (d4_absf(d) > cfg->ref_step) return 0;
        }
    }
    return 1;
}

void d4_on_reference(d4_core_t *c, const d4_frame_t *f) {
    d4_ref_t s;
    s.index = d4_get_u32(f->payload);
    uint32_t ahead = s.index - c->run_tick; /* wraps to a huge number for a late sample */
    for (unsigned i = 0; i < 4; i++) {
        s.q[i] = d4_get_f32(f->payload + 4 + 4 * i);
        s.dq[i] = d4_get_f32(f->payload + 20 + 4 * i);
        s.ddq[i] = d4_get_f32(f->payload + 36 + 4 * i);
    }
    if (c->state != D4_STATE_ENABLED || c->law.law == D4_LAW_NONE || ahead >= D4_REF_DEPTH ||
        !all_finite(f->payload + 4, 12) || !sample_ok(c, &s)) {
        c->ref_error = 1;
        c->ref_rejected++;
        return;
    }
    c->ref[s.index % D4_REF_DEPTH] = s;
    if (c->latest.index == D4_REF_EMPTY || c->latest.index < s.index) c->latest = s;
    if (s.index + 1u > c->ref_end) c->ref_end = s.index + 1u;
}

void d4_on_residual(d4_core_t *c, const d4_frame_t *f) {
    if (c->state != D4_STATE_ENABLED || c->law.law == D4_LAW_NONE || !all_finite(f->payload, 4)) {
        c->ref_error = 1;
        c->ref_rejected++;
        return;
    }
    for (unsigned i = 0; i < 4; i++) c->res_cmd[i] = d4_clampf(d4_get_f32(f->payload + 4 * i), c->res_limit);
    c->res_age = 0;
    c->res_seen = 1;
}

static int first_ok(const d4_core_t *c, const d4_ref_t *first) {
    float q[4];
    d4_joint_q(c, q);
    for (unsigned i = 0; i < 4; i++)
        if (!(d4_absf(first->q[i] - q[i]) <= c->cfg.first_tolerance &&
              d4_absf(first->dq[i]) <= c->cfg.first_velocity))
            return 0;
    return 1;
}

void d4_on_run(d4_core_t *c, const d4_frame_t *f, uint32_t now_us) {
    uint8_t reply = D4_REPLY_OK;
    uint8_t run = f->payload[0];
    uint16_t every = d4_get_u16(f->payload + 1), hold = d4_get_u16(f->payload + 3);
    const int running = c->mode == D4_MODE_RUN;
    if (run == 0) {
        if (c->state == D4_STATE_ENABLED && running) { /* back to the hold, bumpless */
            float preload[4];
            for (unsigned i = 0; i < 4; i++) preload[i] = c->tau_lp[i];
            d4_end_run(c);
            d4_start_hold(c, preload);
        }
    } else if (c->state != D4_STATE_ENABLED) {
        reply = c->state == D4_STATE_FAULT || c->state == D4_STATE_ESTOP ? D4_REPLY_REFUSED_FAULT
                                                                          : D4_REPLY_REFUSED_STATE;
    } else if (running) {
        /* already running: nothing to do (a retransmitted RUN), like ENABLE when ENABLED */
    } else if (c->law.law == D4_LAW_NONE || c->ref[0].index != 0u) {
        reply = D4_REPLY_REFUSED_STATE; /* a run starts with a law and its first sample */
    } else if (!d4_brake_ready(c)) {
        reply = D4_REPLY_NOT_READY;
    } else if (run != 1 || every < 1 || !first_ok(c, &c->ref[0])) {
        reply = D4_REPLY_BAD_VALUE;
    } else {
        for (unsigned i = 0; i < 4; i++) c->offset[i] = c->torque[i];
        d4_end_run(c);
        c->mode = D4_MODE_RUN;
        c->report_every = every;
        c->hold_periods = hold;
        c->dry = 0;
        memset(&c->law_state, 0, sizeof c->law_state);
    }
    d4_send_state(c, reply, now_us);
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
    p[63] = c->mode;
    p[64] = c->brake;
    d4_put_u16(p + 65, (uint16_t)c->ref_rejected);
    c->ref_error = 0;
    d4_queue(c, D4_MSG_REPORT, p, (uint8_t)D4_LEN_REPORT);
}

/* One tick of the run: this tick's sample (or the last pose held), tracking, the law. */
void d4_run_tick(d4_core_t *c, uint32_t now_us) {
    const d4_config_t *cfg = &c->cfg;
    const uint32_t tick = c->run_tick;
    d4_ref_t *r = &c->ref[tick % D4_REF_DEPTH];
    if (r->index == tick) {
        c->last = *r;
        c->have_ref = 1;
        c->dry = 0;
    } else {
        c->dry++;
    }
    r->index = D4_REF_EMPTY;
    if (c->dry > c->hold_periods || !c->have_ref) {
        c->underruns++;
        d4_trip(c, D4_FAULT_BUFFER_UNDERRUN); /* the controlled stop, from this state */
        return;
    }
    static const float rest[4] = {0.0f, 0.0f, 0.0f, 0.0f};
    const float *dq_d = c->dry ? rest : c->last.dq; /* the held sample: its pose, at rest */
    const float *ddq_d = c->dry ? rest : c->last.ddq;
    float q[4], u[4];
    d4_joint_q(c, q);
    int off = 0;
    for (unsigned i = 0; i < 4; i++)
        if (d4_absf(c->last.q[i] - q[i]) > cfg->track_limit) off = 1;
    if (off) {
        if (++c->track >= cfg->track_periods) {
            d4_trip(c, D4_FAULT_TRACKING);
            return;
        }
    } else {
        c->track = 0;
    }
    d4_law_step(&c->law, &c->law_state, q, c->dq, c->last.q, dq_d, ddq_d, cfg->dt, u);
    c->res_age++;
    const int stale = c->res_seen && c->res_age > cfg->residual_timeout_periods;
    const float lim = cfg->torque_limit, fsv = cfg->full_scale_volts, rstep = cfg->residual_step;
    uint8_t clamped = 0;
    for (unsigned i = 0; i < 4; i++) {
        float goal = stale ? 0.0f : c->res_cmd[i];
        float ri = c->residual[i];
        if (goal - ri > rstep) ri = ri + rstep;
        else if (goal - ri < -rstep) ri = ri - rstep;
        else ri = goal;
        c->residual[i] = ri;
        float v = u[i] > fsv ? fsv : (u[i] < -fsv ? -fsv : u[i]);
        float t = v * cfg->nm_per_volt + ri;
        if (tick == 0u) c->offset[i] = c->offset[i] - t; /* bumpless transfer */
        if (tick < cfg->transfer_periods)
            t = t + c->offset[i] * (1.0f - (float)tick / (float)cfg->transfer_periods);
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
        c->torque[i] = t;
    }
    c->clamped = clamped;
    if (tick % c->report_every == 0u) send_report(c, tick, now_us);
    c->run_tick = tick + 1u;
}
