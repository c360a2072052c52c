/* The paper's four control laws on the MCU, in float32: the same equations as baselines/.
 *
 *   PID  (eq 12): I <- I + x dt;  u = Kp x + KI I + KD (x_dot T)            x = e
 *   SPID (eq 13): the PID law on x = e* = e + beta int(delta e) (eqs 10-11)
 *   SMC  (eqs 14-20): s = lam x + x_dot T;  u = lam x_dot T + (q_dd_d + ff) T^2 + k s + eta sw(s)
 *   SSMC (eqs 25-31): the SMC law on e*, e*_dot, ff = beta delta e_dot
 *
 * e = q_d - q in DEGREES, e_dot from the measured velocity (deg/s), u in VOLTS of the drives'
 * analog command; T the derivative time unit (the period for "per sample", or 1 s); the
 * integrals (I, int delta e) by the rectangle rule, updated before use; sw = sign, or s/phi
 * saturated inside a boundary layer phi > 0. The torque is clip(u, +-full scale volts) times
 * command_full_scale_torque / command_full_scale_volts (docs/protocol.md section 1).
 */
#ifndef D4_LAW_H
#define D4_LAW_H

#include <stdint.h>

#define D4_LAW_NONE 0u
#define D4_LAW_PID 1u
#define D4_LAW_SPID 2u
#define D4_LAW_SMC 3u
#define D4_LAW_SSMC 4u

typedef struct {
    uint32_t law;           /* D4_LAW_* */
    float time_unit;        /* T, s */
    float boundary_layer;   /* phi; 0: sign(s) */
    float residual_limit;   /* N*m: the RESIDUAL's bound (the residual agent's authority) */
    float gain[4][4];       /* [parameter][joint]: PID kp ki kd beta; SMC lam k eta beta */
} d4_law_t;

/* What a LAW may ask (docs/protocol.md 8c): the loop at the lightest pose with one period of
 * delay stays stable. The ratios are fixed; the bounds come from the configuration. */
typedef struct {
    float full_scale_volts;  /* eta at most this */
    float torque_limit;      /* residual_limit at most this */
    float period;            /* T at least this */
    float kp_max;            /* V/deg: the effective proportional gain */
    float kd_max;            /* V*s/deg: the effective derivative gain */
} d4_law_bounds_t;
#define D4_LAW_KD_PER_KP 0.002f /* s: kd_eff >= this x kp_eff */
#define D4_LAW_KI_PER_KP 20.0f  /* 1/s: ki_eff <= this x kp_eff */
#define D4_LAW_ETA_SIGN_MAX 1.0f /* V: eta with sign(s), phi = 0 */

typedef struct {
    float integral[4];      /* int x dt (PID, SPID), deg*s */
    float sync_integral[4]; /* int delta e dt (SPID, SSMC), deg*s */
} d4_law_state_t;

/* Checks a law's parameters: 0 when usable, -1 when out of range (refused by the MCU). */
int d4_law_check(const d4_law_t *law, const d4_law_bounds_t *b);

/* One step: u (V) from the joint state and the reference (rad, rad/s, rad/s^2), dt in s. */
void d4_law_step(const d4_law_t *law, d4_law_state_t *st, const float q[4], const float dq[4],
                 const float q_d[4], const float dq_d[4], const float ddq_d[4], float dt,
                 float u[4]);

#endif
