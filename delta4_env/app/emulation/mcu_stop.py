"""The reference MCU's hold, controlled stop and brake (docs/protocol.md section 8b).

A mixin of :class:`~.mcu.Mcu`, written like ``firmware/core/d4_stop.c`` (float32, the same order
of operations), so that the three MCUs stay byte-identical:

- the **hold**: a joint PID (SI units) around a held pose, its integrator preloaded with the
  gravity torque (ENABLE's feed-forward, or the torque output when a stop begins), bounded;
- the **controlled stop** (IEC 60204-1 category 1, SS1-like): the reference velocity
  decelerates from the measured one to zero at ``stop_decel`` under the hold law, standstill,
  the brake engages while the torque holds, the torque ramps to zero while a slip check watches
  the joints, then servo off. Without a brake (or a brake that slips) it ends in a powered hold;
- **category 0** (e-stop button, drive alarm, encoder error, plant): servo off and the brake
  commanded at once.
"""

from __future__ import annotations

from typing import Any

from delta4_env.app.emulation.mcu_config import F32, McuConfig
from delta4_env.backends.serial.protocol import N_JOINTS, Brake, Fault, Mode

PHASE_DECEL, PHASE_ENGAGE, PHASE_RELEASE, PHASE_WATCH = 0, 1, 2, 3
ZERO = F32(0.0)
PRELOAD_ALPHA = F32(0.03125)  # 1/32 per tick: the filter of the preload (~32 ms at 1 kHz)


class McuStop:
    """The hold/stop/brake part of the reference MCU; :class:`~.mcu.Mcu` provides the rest."""

    config: McuConfig
    counts: list[int]
    _dq: list[Any]
    _torque: list[Any]
    _limit: Any
    _res32: Any
    _dt32: Any

    def _stop_init(self) -> None:
        cfg = self.config
        self.mode = Mode.OFF
        self.brake = Brake.ENGAGED if cfg.brake else Brake.NONE
        self._brake_timer = 0
        self._target = [ZERO] * N_JOINTS  # the held pose / the stop's reference, rad
        self._vref = [ZERO] * N_JOINTS  # the stop's reference velocity, rad/s
        self._integ = [ZERO] * N_JOINTS  # the hold's integrator, N*m
        self._phase = PHASE_DECEL
        self._phase_ticks = 0
        self._still = 0
        self._released_tau = [ZERO] * N_JOINTS
        self._tau_lp = [ZERO] * N_JOINTS  # the torque output low-passed: the stops' preload
        self.stops = 0
        self._kp, self._kd, self._ki = F32(cfg.hold_kp), F32(cfg.hold_kd), F32(cfg.hold_ki)
        self._ilim = F32(cfg.hold_integral_limit)
        self._decel_step = F32(F32(cfg.stop_decel) * F32(cfg.dt32))
        self._vstill = F32(cfg.still_velocity)
        self._slip = F32(cfg.slip_limit)

    # ---- the brake -------------------------------------------------------------------------
    @property
    def brake_released(self) -> bool:
        """The brake output: True while the brake coil is energised (released)."""
        if self.brake == Brake.RELEASED:
            return True
        delay = self.config.brake_delay_periods
        return self.brake == Brake.RELEASING and self._brake_timer >= delay

    def _brake_release(self) -> None:
        if self.brake != Brake.NONE:
            self.brake = Brake.RELEASING
            self._brake_timer = 0

    def _brake_engage(self) -> None:
        if self.brake in (Brake.RELEASING, Brake.RELEASED):
            self.brake = Brake.ENGAGING
            self._brake_timer = 0

    def _brake_tick(self) -> None:
        cfg = self.config
        if self.brake == Brake.RELEASING:
            self._brake_timer += 1
            if self._brake_timer >= cfg.brake_delay_periods + cfg.brake_release_periods:
                self.brake = Brake.RELEASED
        elif self.brake == Brake.ENGAGING:
            self._brake_timer += 1
            if self._brake_timer >= cfg.brake_engage_periods:
                self.brake = Brake.ENGAGED

    @property
    def brake_ready(self) -> bool:
        """Torque other than the hold may be output: the brake released, or no brake."""
        return self.brake in (Brake.RELEASED, Brake.NONE)

    # ---- the hold --------------------------------------------------------------------------
    def _q32(self) -> list[Any]:
        return [F32(c) * self._res32 for c in self.counts]

    def _clamp(self, x: Any, lim: Any) -> Any:
        return lim if x > lim else (-lim if x < -lim else x)

    def _hold_law(self) -> None:
        """One tick of the hold law toward ``_target`` at ``_vref``: the torque output."""
        q = self._q32()
        dt = self._dt32
        for i in range(N_JOINTS):
            e = self._target[i] - q[i]
            self._integ[i] = self._clamp(self._integ[i] + self._ki * e * dt, self._ilim)
            t = self._integ[i] + self._kp * e + self._kd * (self._vref[i] - self._dq[i])
            self._torque[i] = self._clamp(t, self._limit)

    def _start_hold(self, preload: list[Any]) -> None:
        """Hold the pose measured now, the integrator preloaded (bounded)."""
        self.mode = Mode.HOLD
        self._target = self._q32()
        self._vref = [ZERO] * N_JOINTS
        self._integ = [self._clamp(F32(g), self._ilim) for g in preload]
        self._tau_lp = list(self._integ)

    def _filter_load(self) -> None:
        """Once per tick, before anything else acts: the torque output low-passed."""
        for i in range(N_JOINTS):
            lp = self._tau_lp[i]
            self._tau_lp[i] = lp + PRELOAD_ALPHA * (self._torque[i] - lp)

    # ---- the stops -------------------------------------------------------------------------
    def _powered(self) -> bool:
        return self.mode != Mode.OFF

    def _begin_stop(self) -> None:
        """Category 1: the controlled stop from the state measured now (bumpless)."""
        if self.mode in (Mode.OFF, Mode.STOP):
            return
        vmax = F32(min(self.config.ref_velocity, 3.4e38))  # as the C config stores it
        self._end_run()
        preload = list(self._tau_lp)  # the load over ~32 ms, not this tick's (a law's jolt)
        self.mode = Mode.STOP
        self._target = self._q32()
        self._vref = [self._clamp(v, vmax) for v in self._dq]
        self._integ = [self._clamp(t, self._ilim) for t in preload]
        self._recovery = 0
        self._phase = PHASE_DECEL
        self._phase_ticks = 0
        self._still = 0
        self.stops += 1

    def _power_off(self) -> None:
        """Category 0: servo off and the brake commanded now."""
        self._end_run()
        self._recovery = 0
        self.mode = Mode.OFF
        self._torque = [ZERO] * N_JOINTS
        self._brake_engage()

    def _stop_tick(self) -> None:
        cfg = self.config
        self._phase_ticks += 1
        if self._phase == PHASE_DECEL:
            step, dt = self._decel_step, self._dt32
            moving = False
            for i in range(N_JOINTS):
                v = self._vref[i]
                if v > step:
                    v = v - step
                elif v < -step:
                    v = v + step
                else:
                    v = ZERO
                self._vref[i] = v
                self._target[i] = self._target[i] + v * dt
                if v != ZERO or abs(self._dq[i]) >= self._vstill:
                    moving = True
            self._hold_law()
            self._still = 0 if moving else self._still + 1
            if self._still >= cfg.still_periods or self._phase_ticks >= cfg.stop_timeout_periods:
                if self.brake == Brake.NONE:
                    self.mode = Mode.HOLD  # no brake: the stop ends in a powered hold
                else:
                    self._phase, self._phase_ticks = PHASE_ENGAGE, 0
                    self._brake_engage()
        elif self._phase == PHASE_ENGAGE:
            self._hold_law()
            if self._phase_ticks >= cfg.engage_hold_periods:
                self._phase, self._phase_ticks = PHASE_RELEASE, 0
                self._released_tau = list(self._torque)
                self._target = self._q32()  # where the brake grips: the slip check's base
        else:  # PHASE_RELEASE, PHASE_WATCH: the brake alone must hold, the drives still on
            q = self._q32()
            if any(abs(q[i] - self._target[i]) > self._slip for i in range(N_JOINTS)):
                self.faults |= int(Fault.BRAKE_SLIP)  # type: ignore[attr-defined]
                self.mode = Mode.HOLD  # the brake does not hold: back under power, latched
                self._hold_law()
                return
            if self._phase == PHASE_WATCH:
                if self._phase_ticks >= cfg.watch_periods:
                    self.mode = Mode.OFF  # servo off: the brake holds
                return
            if self._phase_ticks >= cfg.release_periods:
                self._phase, self._phase_ticks = PHASE_WATCH, 0
                self._torque = [ZERO] * N_JOINTS
                return
            factor = F32(1.0) - F32(self._phase_ticks) / F32(cfg.release_periods)
            self._torque = [t * factor for t in self._released_tau]

    def _end_run(self) -> None:
        raise NotImplementedError
