/* The four laws (d4_law.h), float32, no libm. */
#include "d4_law.h"

#define DEG 57.29577951308232f /* 180 / pi */

static int finite_in(float x, float lo, float hi) { return x == x && x >= lo && x <= hi; }

/* (kp, kd, ki) of one joint as a PD+I around e = 0 (law.py effective_gains, in float32). */
static void effective(const d4_law_t *law, unsigned j, float *kp, float *kd, float *ki) {
    const float a = law->gain[0][j], b = law->gain[1][j], c = law->gain[2][j];
    const float beta = law->gain[3][j], t = law->time_unit, phi = law->boundary_layer;
    if (law->law == D4_LAW_PID || law->law == D4_LAW_SPID) {
        *kp = a + 4.0f * beta * (c * t);
        *kd = c * t;
        *ki = b + 4.0f * beta * a;
        return;
    }
    *kp = b * a + 4.0f * beta * ((a + b) * t);
    *kd = (a + b) * t;
    if (phi > 0.0f) {
        *kp = *kp + c * a / phi;
        *kd = *kd + c * t / phi;
    }
    *ki = 4.0f * beta * (b * a);
}

static int finite(float x) { return x == x && x - x == 0.0f; }

int d4_law_check(const d4_law_t *law, const d4_law_bounds_t *bd) {
    if (law->law > D4_LAW_SSMC) return -1;
    if (!finite_in(law->time_unit, bd->period, 1.0f)) return -1;
    if (!finite_in(law->boundary_layer, 0.0f, 1e6f)) return -1;
    if (!finite_in(law->residual_limit, 0.0f, bd->torque_limit)) return -1;
    if (law->law == D4_LAW_NONE) {
        for (unsigned p = 0; p < 4; p++)
            for (unsigned j = 0; j < 4; j++)
                if (!finite(law->gain[p][j])) return -1;
        return 0;
    }
    for (unsigned j = 0; j < 4; j++) {
        for (unsigned p = 0; p < 3; p++) /* kp ki kd / lam k eta: >= 0, bounded */
            if (!finite_in(law->gain[p][j], 0.0f, 1e5f)) return -1;
        if (!finite_in(law->gain[3][j], 0.0f, 1e3f)) return -1; /* beta, 1/s */
        if (law->law >= D4_LAW_SMC) {
            if (law->gain[2][j] > bd->full_scale_volts) return -1; /* eta */
            if (law->boundary_layer == 0.0f && law->gain[2][j] > D4_LAW_ETA_SIGN_MAX) return -1;
        }
        float kp, kd, ki;
        effective(law, j, &kp, &kd, &ki);
        if (!(kp <= bd->kp_max && kd <= bd->kd_max)) return -1;
        if (kd < D4_LAW_KD_PER_KP * kp || ki > D4_LAW_KI_PER_KP * kp) return -1;
    }
    return 0;
}

static float sw(float s, float phi) {
    if (phi > 0.0f) {
        float r = s / phi;
        return r > 1.0f ? 1.0f : (r < -1.0f ? -1.0f : r);
    }
    return s > 0.0f ? 1.0f : (s < 0.0f ? -1.0f : 0.0f);
}

void d4_law_step(const d4_law_t *law, d4_law_state_t *st, const float q[4], const float dq[4],
                 const float q_d[4], const float dq_d[4], const float ddq_d[4], float dt,
                 float u[4]) {
    float e[4], de[4], x[4], xd[4], ff[4];
    for (unsigned i = 0; i < 4; i++) {
        e[i] = (q_d[i] - q[i]) * DEG;   /* e = q_d - q (section 3.3), deg */
        de[i] = (dq_d[i] - dq[i]) * DEG; /* from the measured velocity, deg/s */
    }
    const int coupled = law->law == D4_LAW_SPID || law->law == D4_LAW_SSMC;
    for (unsigned i = 0; i < 4; i++) {
        unsigned nx = (i + 1u) & 3u, pv = (i + 3u) & 3u; /* ring neighbours 1-2-3-4-1 */
        if (coupled) {
            float beta = law->gain[3][i];
            float d_e = 2.0f * e[i] - e[pv] - e[nx];     /* (delta e)_i, eq 10 */
            float d_de = 2.0f * de[i] - de[pv] - de[nx];
            st->sync_integral[i] = st->sync_integral[i] + d_e * dt;
            x[i] = e[i] + beta * st->sync_integral[i];   /* e*, eq 10 */
            xd[i] = de[i] + beta * d_e;                  /* e*_dot, eq 11 */
            ff[i] = beta * d_de;                         /* eqs 27, 29, 31 */
        } else {
            x[i] = e[i];
            xd[i] = de[i];
            ff[i] = 0.0f;
        }
    }
    const float T = law->time_unit;
    for (unsigned i = 0; i < 4; i++) {
        if (law->law == D4_LAW_PID || law->law == D4_LAW_SPID) {
            st->integral[i] = st->integral[i] + x[i] * dt; /* rectangle rule, before use */
            u[i] = law->gain[0][i] * x[i] + law->gain[1][i] * st->integral[i] +
                   law->gain[2][i] * (xd[i] * T);
        } else if (law->law == D4_LAW_SMC || law->law == D4_LAW_SSMC) {
            float lam = law->gain[0][i], k = law->gain[1][i], eta = law->gain[2][i];
            float s = lam * x[i] + xd[i] * T;                               /* eq 14 / 25 */
            float u_eq = lam * (xd[i] * T) + (ddq_d[i] * DEG + ff[i]) * (T * T) + k * s;
            u[i] = u_eq + eta * sw(s, law->boundary_layer);                 /* eq 20 / 31 */
        } else {
            u[i] = 0.0f;
        }
    }
}
