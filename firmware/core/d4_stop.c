/* The hold, the controlled stop and the brake: docs/protocol.md section 8b.
 *
 * The hold: a joint PID in SI units around a held pose, its integrator preloaded with the
 * gravity torque (ENABLE's feed-forward, or the torque output when a stop begins), bounded.
 * The controlled stop (IEC 60204-1 category 1): the reference velocity decelerates from the
 * measured one to zero under the hold law; at standstill the brake engages while the torque
 * holds; the torque ramps to zero while a slip check watches the joints; then servo off.
 * Without a brake, or with a brake that slips, it ends in a powered hold.
 * The Python reference is delta4_env/app/emulation/mcu_stop.py, operation for operation.
 */
#include "d4_core_int.h"

#define PHASE_DECEL 0u
#define PHASE_ENGAGE 1u
#define PHASE_RELEASE 2u
#define PHASE_WATCH 3u

void d4_stop_init(d4_core_t *c) {
    c->mode = D4_MODE_OFF;
    c->brake = c->cfg.brake ? D4_BRAKE_ENGAGED : D4_BRAKE_NONE;
}

void d4_joint_q(const d4_core_t *c, float q[4]) {
    for (unsigned i = 0; i < D4_N_JOINTS; i++) q[i] = (float)c->counts[i] * c->cfg.resolution;
}

/* ---- the brake ------------------------------------------------------------------------- */
int d4_core_brake_released(const d4_core_t *c) {
    if (c->brake == D4_BRAKE_RELEASED) return 1;
    return c->brake == D4_BRAKE_RELEASING && c->brake_timer >= c->cfg.brake_delay_periods;
}

int d4_core_servo_on(const d4_core_t *c) { return c->mode != D4_MODE_OFF; }

void d4_brake_release(d4_core_t *c) {
    if (c->brake == D4_BRAKE_NONE) return;
    c->brake = D4_BRAKE_RELEASING;
    c->brake_timer = 0;
}

void d4_brake_engage(d4_core_t *c) {
    if (c->brake == D4_BRAKE_RELEASING || c->brake == D4_BRAKE_RELEASED) {
        c->brake = D4_BRAKE_ENGAGING;
        c->brake_timer = 0;
    }
}

void d4_brake_tick(d4_core_t *c) {
    const d4_config_t *cfg = &c->cfg;
    if (c->brake == D4_BRAKE_RELEASING) {
        c->brake_timer++;
        if (c->brake_timer >= cfg->brake_delay_periods + cfg->brake_release_periods)
            c->brake = D4_BRAKE_RELEASED;
    } else if (c->brake == D4_BRAKE_ENGAGING) {
        c->brake_timer++;
        if (c->brake_timer >= cfg->brake_engage_periods) c->brake = D4_BRAKE_ENGAGED;
    }
}

int d4_brake_ready(const d4_core_t *c) {
    return c->brake == D4_BRAKE_RELEASED || c->brake == D4_BRAKE_NONE;
}

/* ---- the hold -------------------------------------------------------------------------- */
void d4_hold_law(d4_core_t *c) {
    const d4_config_t *cfg = &c->cfg;
    float q[4];
    d4_joint_q(c, q);
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        float e = c->target[i] - q[i];
        c->integ[i] = d4_clampf(c->integ[i] + cfg->hold_ki * e * cfg->dt, cfg->hold_integral_limit);
        float t = c->integ[i] + cfg->hold_kp * e + cfg->hold_kd * (c->vref[i] - c->dq[i]);
        c->torque[i] = d4_clampf(t, cfg->torque_limit);
    }
}

void d4_start_hold(d4_core_t *c, const float preload[4]) {
    c->mode = D4_MODE_HOLD;
    d4_joint_q(c, c->target);
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        c->vref[i] = 0.0f;
        c->integ[i] = d4_clampf(preload[i], c->cfg.hold_integral_limit);
        c->tau_lp[i] = c->integ[i];
    }
}

/* ---- the stops ------------------------------------------------------------------------- */
void d4_begin_stop(d4_core_t *c) {
    if (c->mode == D4_MODE_OFF || c->mode == D4_MODE_STOP) return;
    float preload[4];
    d4_end_run(c);
    /* the preload: the load the outputs carried over the last ~32 ms (the torque of this very
       tick may be a law's reaction to a held or refused sample, or noise) */
    for (unsigned i = 0; i < D4_N_JOINTS; i++) preload[i] = c->tau_lp[i];
    c->mode = D4_MODE_STOP;
    d4_joint_q(c, c->target);
    for (unsigned i = 0; i < D4_N_JOINTS; i++) {
        c->vref[i] = d4_clampf(c->dq[i], c->cfg.ref_velocity);
        c->integ[i] = d4_clampf(preload[i], c->cfg.hold_integral_limit);
    }
    c->recovery = 0;
    c->phase = PHASE_DECEL;
    c->phase_ticks = 0;
    c->still = 0;
    c->stops++;
}

void d4_power_off(d4_core_t *c) {
    d4_end_run(c);
    c->recovery = 0;
    c->mode = D4_MODE_OFF;
    for (unsigned i = 0; i < D4_N_JOINTS; i++) c->torque[i] = 0.0f;
    d4_brake_engage(c);
}

void d4_stop_tick(d4_core_t *c) {
    const d4_config_t *cfg = &c->cfg;
    c->phase_ticks++;
    if (c->phase == PHASE_DECEL) {
        const float step = cfg->stop_decel * cfg->dt;
        int moving = 0;
        for (unsigned i = 0; i < D4_N_JOINTS; i++) {
            float v = c->vref[i];
            if (v > step) v = v - step;
            else if (v < -step) v = v + step;
            else v = 0.0f;
            c->vref[i] = v;
            c->target[i] = c->target[i] + v * cfg->dt;
            if (v != 0.0f || d4_absf(c->dq[i]) >= cfg->still_velocity) moving = 1;
        }
        d4_hold_law(c);
        c->still = moving ? 0u : c->still + 1u;
        if (c->still >= cfg->still_periods || c->phase_ticks >= cfg->stop_timeout_periods) {
            if (c->brake == D4_BRAKE_NONE) {
                c->mode = D4_MODE_HOLD; /* no brake: the stop ends in a powered hold */
            } else {
                c->phase = PHASE_ENGAGE;
                c->phase_ticks = 0;
                d4_brake_engage(c);
            }
        }
    } else if (c->phase == PHASE_ENGAGE) {
        d4_hold_law(c);
        if (c->phase_ticks >= cfg->engage_hold_periods) {
            c->phase = PHASE_RELEASE;
            c->phase_ticks = 0;
            for (unsigned i = 0; i < D4_N_JOINTS; i++) c->released_tau[i] = c->torque[i];
            d4_joint_q(c, c->target); /* where the brake grips: the slip check's base */
        }
    } else { /* release, watch: the brake alone must hold, the drives still on */
        float q[4];
        d4_joint_q(c, q);
        for (unsigned i = 0; i < D4_N_JOINTS; i++) {
            if (d4_absf(q[i] - c->target[i]) > cfg->slip_limit) {
                c->faults |= D4_FAULT_BRAKE_SLIP; /* back under power, latched */
                c->mode = D4_MODE_HOLD;
                d4_hold_law(c);
                return;
            }
        }
        if (c->phase == PHASE_WATCH) {
            if (c->phase_ticks >= cfg->watch_periods) c->mode = D4_MODE_OFF; /* the brake holds */
            return;
        }
        if (c->phase_ticks >= cfg->release_periods) {
            c->phase = PHASE_WATCH;
            c->phase_ticks = 0;
            for (unsigned i = 0; i < D4_N_JOINTS; i++) c->torque[i] = 0.0f;
            return;
        }
        float factor = 1.0f - (float)c->phase_ticks / (float)cfg->release_periods;
        for (unsigned i = 0; i < D4_N_JOINTS; i++) c->torque[i] = c->released_tau[i] * factor;
    }
}
