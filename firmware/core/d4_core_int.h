/* Internal to the core: what d4_core.c, d4_run.c and d4_stop.c share. Not for boards. */
#ifndef D4_CORE_INT_H
#define D4_CORE_INT_H

#include "d4_core.h"

/* d4_core.c */
void d4_send_state(d4_core_t *c, uint8_t reply, uint32_t now_us);
void d4_queue(d4_core_t *c, uint8_t type, const uint8_t *payload, uint8_t len);
void d4_trip(d4_core_t *c, uint32_t bit);  /* category 1: FAULT, the controlled stop */
void d4_trip0(d4_core_t *c, uint32_t bit); /* category 0: FAULT, servo off, brake now */
void d4_end_run(d4_core_t *c);             /* the outputs leave TORQUE or RUN */
int d4_is_finite(float x);
static inline float d4_clampf(float x, float lim) { return x > lim ? lim : (x < -lim ? -lim : x); }
static inline float d4_absf(float x) { return x < 0.0f ? -x : x; }

/* d4_stop.c */
#define D4_PRELOAD_ALPHA 0.03125f /* 1/32 per tick: the filter of tau_lp (~32 ms at 1 kHz) */
void d4_stop_init(d4_core_t *c);
void d4_brake_release(d4_core_t *c);
void d4_brake_engage(d4_core_t *c);
void d4_brake_tick(d4_core_t *c);
int d4_brake_ready(const d4_core_t *c);
void d4_hold_law(d4_core_t *c);
void d4_start_hold(d4_core_t *c, const float preload[4]);
void d4_begin_stop(d4_core_t *c);
void d4_power_off(d4_core_t *c);
void d4_stop_tick(d4_core_t *c);
void d4_joint_q(const d4_core_t *c, float q[4]);

/* d4_run.c */
void d4_clear_buffer(d4_core_t *c);
void d4_on_law(d4_core_t *c, const d4_frame_t *f, uint32_t now_us);
void d4_on_reference(d4_core_t *c, const d4_frame_t *f);
void d4_on_residual(d4_core_t *c, const d4_frame_t *f);
void d4_on_run(d4_core_t *c, const d4_frame_t *f, uint32_t now_us);
void d4_run_tick(d4_core_t *c, uint32_t now_us);

#endif
