"""The reference MCU's on-board law (docs/protocol.md section 16): LAW, REFERENCE, RESIDUAL,
RUN, the run's tick with its underrun hold, tracking supervision and bumpless transfer, REPORT.
A mixin of :class:`~.mcu.Mcu`, written like ``firmware/core/d4_run.c`` (float32, the same
order of operations)."""

from __future__ import annotations

from typing import Any

import numpy as np

from delta4_env.app.emulation.mcu_config import F32, McuConfig
from delta4_env.app.emulation.mcu_law import LawState, law_step
from delta4_env.backends.serial.law import LawBounds, LawParams
from delta4_env.backends.serial.protocol import (
    N_JOINTS,
    Fault,
    Law,
    McuState,
    Mode,
    MsgType,
    Reply,
    encode,
)

REF_DEPTH = 256  # firmware/core/d4_core.h D4_REF_DEPTH


class McuRun:
    """The run part of the reference MCU; :class:`~.mcu.Mcu` provides the rest."""

    config: McuConfig
    state: McuState
    mode: Mode
    law: LawParams | None
    counts: list[int]
    _dq: list[Any]
    _torque: list[Any]

    def _clear_buffer(self) -> None:
        self._ref = {}
        self._ref_end = 0
        self.run_tick = 0
        self._have_ref = False
        self._last = None
        self._latest: tuple | None = None  # the latest sample accepted

    def law_bounds(self) -> LawBounds:
        cfg = self.config
        return LawBounds(
            cfg.full_scale_volts,
            cfg.torque_limit,
            cfg.dt32,
            cfg.law_kp_max,
            cfg.law_kd_max,
        )

    def _law_frame(self, payload: bytes, now: int) -> None:
        reply = Reply.OK
        if self.state == McuState.IDLE or (self.state == McuState.ENABLED and self.running):
            reply = Reply.REFUSED_STATE
        elif self.state in (McuState.FAULT, McuState.ESTOP):
            reply = Reply.REFUSED_FAULT
        else:
            vals = np.frombuffer(payload[1:], dtype="<f4")
            law_id = payload[0]
            try:
                law = Law(law_id)
            except ValueError:
                law = None
            params = None
            if law is not None:
                g = vals[3:]
                params = LawParams(
                    law,
                    float(vals[0]),
                    float(vals[1]),
                    tuple(tuple(float(g[4 * p + j]) for j in range(4)) for p in range(4)),
                    float(vals[2]),
                )
            if params is None or not params.check(self.law_bounds()):
                reply = Reply.BAD_VALUE
            else:
                self.law = params
                self._gains32 = [[F32(x) for x in row] for row in params.gains]
                self._res_limit = F32(params.residual_limit)
                self._law_state = LawState()
                self._clear_buffer()
                self._residual = [F32(0.0)] * N_JOINTS
                self._res_cmd = [F32(0.0)] * N_JOINTS
                self._res_seen = False
        self._state_frame(reply, now)

    def _law_active(self) -> bool:
        return self.law is not None and self.law.law != Law.NONE

    def _sample(self, index: int) -> tuple | None:
        """Sample ``index`` if the MCU still holds it (in the buffer, or in use)."""
        r = self._ref.get(index % REF_DEPTH)
        if r is not None and r[0] == index:
            return r
        if self._last is not None and self._last[0] == index:
            return self._last
        return None

    def _sample_ok(self, index: int, v: list[Any]) -> bool:
        """A sample against the physics: range, velocity, acceleration, its predecessor."""
        cfg = self.config
        lo, hi = F32(max(cfg.ref_lower, -3.4e38)), F32(min(cfg.ref_upper, 3.4e38))
        vmax, amax = F32(min(cfg.ref_velocity, 3.4e38)), F32(cfg.ref_accel)
        k = F32(0.5) / F32(cfg.stop_decel)  # the controlled stop's distance: dq |dq| / 2a
        for i in range(N_JOINTS):
            if abs(v[4 + i]) > vmax or abs(v[8 + i]) > amax:
                return False
            end = v[i] + v[4 + i] * abs(v[4 + i]) * k  # where a stop from this sample ends
            if not (lo <= v[i] <= hi and lo <= end <= hi):
                return False
        latest = self._latest
        if latest is not None and latest[0] < index:  # across refused or lost samples too
            prev, gap = latest, index - latest[0]
        else:
            prev, gap = (self._sample(index - 1) if index > 0 else None), 1
        if prev is not None:
            h = F32(0.5) * self._dt32 * F32(gap)
            tol = F32(cfg.ref_step)
            for i in range(N_JOINTS):
                d = (v[i] - prev[1][i]) - (v[4 + i] + prev[2][i]) * h
                if abs(d) > tol:
                    return False
        return True

    def _reference(self, payload: bytes) -> None:
        index = int.from_bytes(payload[0:4], "little")
        vals = np.frombuffer(payload[4:], dtype="<f4")
        ahead = (index - self.run_tick) & 0xFFFFFFFF
        ok = (
            self.state == McuState.ENABLED
            and self._law_active()
            and ahead < REF_DEPTH
            and bool(np.all(np.isfinite(vals)))
        )
        v = [F32(x) for x in vals]
        if not ok or not self._sample_ok(index, v):
            self._ref_error = True
            self.ref_rejected += 1
            return
        self._ref[index % REF_DEPTH] = (index, v[0:4], v[4:8], v[8:12])
        if self._latest is None or self._latest[0] < index:
            self._latest = self._ref[index % REF_DEPTH]
        if index + 1 > self._ref_end:
            self._ref_end = index + 1

    def _residual_frame(self, payload: bytes) -> None:
        tau = np.frombuffer(payload, dtype="<f4")
        if self.state != McuState.ENABLED or not self._law_active() or not np.all(np.isfinite(tau)):
            self._ref_error = True
            self.ref_rejected += 1
            return
        lim = self._res_limit
        self._res_cmd = [lim if t > lim else (-lim if t < -lim else F32(t)) for t in tau]
        self._res_age = 0
        self._res_seen = True

    def _first_ok(self, first: tuple) -> bool:
        """The run's first sample at the current pose, at rest."""
        tol, vmax = F32(self.config.first_tolerance), F32(self.config.first_velocity)
        q = [F32(c) * self._res32 for c in self.counts]
        return all(
            abs(first[1][i] - q[i]) <= tol and abs(first[2][i]) <= vmax for i in range(N_JOINTS)
        )

    def _run_frame(self, payload: bytes, now: int) -> None:
        reply = Reply.OK
        run = payload[0]
        every = int.from_bytes(payload[1:3], "little")
        hold = int.from_bytes(payload[3:5], "little")
        first = self._ref.get(0)
        if run == 0:
            if self.state == McuState.ENABLED and self.running:
                preload = list(self._tau_lp)
                self._end_run()
                self._start_hold(preload)  # RUN 0 returns to the hold, bumpless
        elif self.state != McuState.ENABLED:
            latched = self.state in (McuState.FAULT, McuState.ESTOP)
            reply = Reply.REFUSED_FAULT if latched else Reply.REFUSED_STATE
        elif self.running:
            pass  # already running: nothing to do (a retransmitted RUN)
        elif not self._law_active() or first is None or first[0] != 0:
            reply = Reply.REFUSED_STATE
        elif not self.brake_ready:
            reply = Reply.NOT_READY
        elif run != 1 or every < 1 or not self._first_ok(first):
            reply = Reply.BAD_VALUE
        else:
            self._offset = list(self._torque)  # the output now: the transfer starts from it
            self._end_run()
            self.mode = Mode.RUN
            self._report_every, self._hold = every, hold
            self._dry = 0
            self._law_state = LawState()
        self._state_frame(reply, now)

    def _run_tick(self, now: int) -> None:
        cfg = self.config
        tick = self.run_tick
        slot = tick % REF_DEPTH
        r = self._ref.get(slot)
        if r is not None and r[0] == tick:
            self._last = r
            self._have_ref = True
            self._dry = 0
        else:
            self._dry += 1
        self._ref.pop(slot, None)
        if self._dry > self._hold or not self._have_ref:
            self.underruns += 1
            self._trip(Fault.BUFFER_UNDERRUN)  # the controlled stop, from this state
            return
        assert self._last is not None and self.law is not None
        _, q_d, dq_d, ddq_d = self._last
        if self._dry:  # the held sample: its pose, at rest (decided in v4)
            dq_d = ddq_d = [F32(0.0)] * N_JOINTS
        q = [F32(c) * self._res32 for c in self.counts]
        track = F32(cfg.track_limit)
        if any(abs(q_d[i] - q[i]) > track for i in range(N_JOINTS)):
            self._track += 1
            if self._track >= cfg.track_periods:
                self._trip(Fault.TRACKING)
                return
        else:
            self._track = 0
        u = law_step(
            self.law, self._gains32, self._law_state, q, self._dq, q_d, dq_d, ddq_d, self._dt32
        )
        self._res_age += 1
        stale = self._res_seen and self._res_age > cfg.residual_timeout_periods
        rstep = F32(cfg.residual_step)
        lim, fsv = self._limit, self._fsv
        clamped = False
        for i in range(N_JOINTS):
            goal = F32(0.0) if stale else self._res_cmd[i]
            r_i = self._residual[i]
            if goal - r_i > rstep:
                r_i = r_i + rstep
            elif goal - r_i < -rstep:
                r_i = r_i - rstep
            else:
                r_i = goal
            self._residual[i] = r_i
            v = fsv if u[i] > fsv else (-fsv if u[i] < -fsv else u[i])
            t = v * self._npv + r_i
            if tick == 0:  # bumpless transfer: the offset from the torque before the run
                self._offset[i] = self._offset[i] - t
            if tick < cfg.transfer_periods:
                t = t + self._offset[i] * (F32(1.0) - F32(tick) / F32(cfg.transfer_periods))
            if t > lim:
                t, clamped = lim, True
            elif t < -lim:
                t, clamped = -lim, True
            if self._recovery & (1 << i) and (
                (self.counts[i] > cfg.hard_upper_counts and t > 0)
                or (self.counts[i] < cfg.hard_lower_counts and t < 0)
            ):
                t = F32(0.0)
            self._torque[i] = t
        self._clamped = clamped
        if tick % self._report_every == 0:
            self._report(tick, now)
        self.run_tick = tick + 1

    def _report(self, tick: int, now: int) -> None:
        left = self._ref_end - (tick + 1) if self._ref_end > tick + 1 else 0
        flags = self.flags()
        self._ref_error = False
        self._send(
            encode(
                MsgType.REPORT,
                self._next_seq(),
                mcu_time_us=now,
                tick=tick & 0xFFFFFFFF,
                buffered=left & 0xFFFF,
                mcu_state=int(self.state),
                fault_flags=flags,
                counts=self.counts,
                dq=[float(x) for x in self._dq],
                tau_applied=list(self.torque),
                mode=int(self.mode),
                brake=int(self.brake),
                ref_rejected=self.ref_rejected & 0xFFFF,
            )
        )
