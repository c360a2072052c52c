"""The reference MCU's on-board law (docs/protocol.md section 16): LAW, REFERENCE, RESIDUAL,
RUN, the run's tick with its underrun hold and ramp, REPORT. A mixin of :class:`~.mcu.Mcu`,
written like ``firmware/core/d4_core.c`` (float32, the same order of operations)."""

from __future__ import annotations

from typing import Any

import numpy as np

from delta4_env.app.emulation.mcu_config import F32, McuConfig
from delta4_env.app.emulation.mcu_law import LawState, law_step
from delta4_env.backends.serial.law import LawParams
from delta4_env.backends.serial.protocol import (
    N_JOINTS,
    Fault,
    Law,
    McuState,
    MsgType,
    Reply,
    encode,
)

REF_DEPTH = 256  # firmware/core/d4_core.h D4_REF_DEPTH


class McuRun:
    """The run part of the reference MCU; :class:`~.mcu.Mcu` provides the rest."""

    config: McuConfig
    state: McuState
    law: LawParams | None
    running: bool
    counts: list[int]
    _dq: list[Any]
    _torque: list[Any]

    def _clear_buffer(self) -> None:
        self._ref = {}
        self._ref_end = 0
        self.run_tick = 0
        self._have_ref = False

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
                g = vals[2:]
                params = LawParams(
                    law,
                    float(vals[0]),
                    float(vals[1]),
                    tuple(tuple(float(g[4 * p + j]) for j in range(4)) for p in range(4)),
                )
            if params is None or not params.check(self.config.full_scale_volts):
                reply = Reply.BAD_VALUE
            else:
                self.law = params
                self._gains32 = [[F32(x) for x in row] for row in params.gains]
                self._law_state = LawState()
                self._clear_buffer()
        self._state_frame(reply, now)

    def _law_active(self) -> bool:
        return self.law is not None and self.law.law != Law.NONE

    def _reference(self, payload: bytes) -> None:
        index = int.from_bytes(payload[0:4], "little")
        vals = np.frombuffer(payload[4:], dtype="<f4")
        ahead = (index - self.run_tick) & 0xFFFFFFFF
        if (
            self.state != McuState.ENABLED
            or not self._law_active()
            or ahead >= REF_DEPTH
            or not np.all(np.isfinite(vals))
        ):
            self._ref_error = True
            self.ref_rejected += 1
            return
        v = [F32(x) for x in vals]
        self._ref[index % REF_DEPTH] = (index, v[0:4], v[4:8], v[8:12])
        if index + 1 > self._ref_end:
            self._ref_end = index + 1

    def _residual_frame(self, payload: bytes) -> None:
        tau = np.frombuffer(payload, dtype="<f4")
        if self.state != McuState.ENABLED or not self._law_active() or not np.all(np.isfinite(tau)):
            self._ref_error = True
            self.ref_rejected += 1
            return
        lim = self._limit
        self._residual = [lim if t > lim else (-lim if t < -lim else F32(t)) for t in tau]

    def _run_frame(self, payload: bytes, now: int) -> None:
        reply = Reply.OK
        run = payload[0]
        every = int.from_bytes(payload[1:3], "little")
        hold = int.from_bytes(payload[3:5], "little")
        ramp = int.from_bytes(payload[5:7], "little")
        first = self._ref.get(0)
        if run == 0:
            if self.state == McuState.ENABLED and self.running:
                self._zero()
                self._clear_buffer()
        elif self.state != McuState.ENABLED:
            latched = self.state in (McuState.FAULT, McuState.ESTOP)
            reply = Reply.REFUSED_FAULT if latched else Reply.REFUSED_STATE
        elif self.running:
            pass  # already running: nothing to do (a retransmitted RUN)
        elif not self._law_active() or first is None or first[0] != 0:
            reply = Reply.REFUSED_STATE
        elif run != 1 or every < 1 or ramp < 1:
            reply = Reply.BAD_VALUE
        else:
            self.running = True
            self._armed = False
            self._report_every, self._hold, self._ramp_periods = every, hold, ramp
            self._dry = self._ramp = 0
            self._law_state = LawState()
        self._state_frame(reply, now)

    def _run_tick(self, now: int) -> None:
        cfg = self.config
        tick = self.run_tick
        slot = tick % REF_DEPTH
        r = self._ref.get(slot)
        if r is not None and r[0] == tick and self._ramp == 0:
            self._last = r
            self._have_ref = True
            self._dry = 0
        else:
            self._dry += 1
        self._ref.pop(slot, None)
        factor = F32(1.0)
        if self._dry > self._hold or not self._have_ref:
            self._ramp += 1
            if self._ramp == 1:
                self.underruns += 1
            if self._ramp >= self._ramp_periods or not self._have_ref:
                self._trip(Fault.BUFFER_UNDERRUN)
                return
            factor = F32(1.0) - F32(self._ramp) / F32(self._ramp_periods)
        assert self._last is not None and self.law is not None
        _, q_d, dq_d, ddq_d = self._last
        q = [F32(c) * self._res32 for c in self.counts]
        u = law_step(
            self.law, self._gains32, self._law_state, q, self._dq, q_d, dq_d, ddq_d, self._dt32
        )
        lim, fsv = self._limit, self._fsv
        clamped = False
        for i in range(N_JOINTS):
            v = fsv if u[i] > fsv else (-fsv if u[i] < -fsv else u[i])
            t = v * self._npv + self._residual[i]
            if t > lim:
                t, clamped = lim, True
            elif t < -lim:
                t, clamped = -lim, True
            if self._recovery & (1 << i) and (
                (self.counts[i] > cfg.hard_upper_counts and t > 0)
                or (self.counts[i] < cfg.hard_lower_counts and t < 0)
            ):
                t = F32(0.0)
            self._torque[i] = t * factor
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
            )
        )
