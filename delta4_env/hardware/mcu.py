"""The MCU firmware's logic as a pure state machine (no I/O, no threads, time passed in).

This is the executable form of docs/protocol.md sections 5-7: the emulator drives it from a
pseudo-terminal, the tests drive it with a fake clock, and the STM32 firmware mirrors it
(``on_frame`` is the UART/USB receive handler, ``tick`` the 1 kHz timer interrupt).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from delta4_env.description import RobotDescription
from delta4_env.hardware.protocol import (
    ESTOP_FAULTS,
    LATCHED_FAULTS,
    N_JOINTS,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    EstopReason,
    Fault,
    McuState,
    Message,
    MsgType,
    Reply,
    encode,
    seq_newer,
)


@dataclasses.dataclass(frozen=True)
class McuConfig:
    """Firmware constants; ``hard_*`` are its own limits, outside the host's soft limits."""

    control_dt: float = 1e-3
    watchdog_periods: int = 5
    torque_limit: float = 3.8  # N*m, the DAC clamp (= peak torque at full-scale volts)
    encoder_bits: int = 17
    hard_lower: float = -math.inf  # rad
    hard_upper: float = math.inf  # rad
    hard_velocity: float = math.inf  # rad/s
    version: int = PROTOCOL_VERSION
    schema_hash: int = SCHEMA_HASH

    @classmethod
    def from_description(
        cls,
        desc: RobotDescription,
        control_dt: float = 1e-3,
        watchdog_periods: int = 5,
        limit_margin: float = math.radians(5.0),
        velocity_factor: float = 1.5,
        **changes: object,
    ) -> McuConfig:
        """Limits from a description: hard joint band ``limit_margin`` outside the description's."""
        return cls(
            control_dt=control_dt,
            watchdog_periods=watchdog_periods,
            torque_limit=desc.peak_torque,
            encoder_bits=desc.encoder_bits,
            hard_lower=desc.joint_lower - limit_margin,
            hard_upper=desc.joint_upper + limit_margin,
            hard_velocity=desc.max_joint_velocity * velocity_factor,
            **changes,  # type: ignore[arg-type]
        )

    @property
    def period_us(self) -> int:
        return round(self.control_dt * 1e6)

    @property
    def resolution(self) -> float:
        return 2.0 * math.pi / (2**self.encoder_bits)


class Mcu:
    """One MCU. Feed it decoded frames and 1 kHz ticks; it returns the frames to send back.

    The measured joint state comes in through :meth:`set_measurement`; the torque it outputs to
    the drives is :attr:`applied` (zero whenever the state is not ENABLED).
    """

    def __init__(self, config: McuConfig, now: float = 0.0) -> None:
        if config.watchdog_periods < 1:
            raise ValueError("watchdog_periods must be >= 1")
        self.config = config
        self.t0 = now
        self.state = McuState.IDLE
        self.faults = Fault(0)  # latched flags
        # 4-element state as plain lists: numpy is slow at this size
        self.applied: list[float] = [0.0] * N_JOINTS
        self.counts: list[int] = [0] * N_JOINTS
        self.dq: list[float] = [0.0] * N_JOINTS
        self.q: list[float] = [0.0] * N_JOINTS
        # hardware inputs (set by the emulator's fault injection / the operator)
        self.estop_button = False
        self.drive_alarm = [False] * N_JOINTS
        # bookkeeping
        self._tx_seq = 0
        self._last_rx_seq = 0
        self._last_torque_seq: int | None = None
        self._last_cmd_time = now
        self._armed = False
        self._clamped = False
        self._rx_error = False
        self.rx_bad_frames = 0
        self.torque_commands = 0
        self.watchdog_trips = 0
        self.watchdog_latencies: list[float] = []  # s, last fresh TORQUE -> zero torque
        self.last_estop_reason: EstopReason | None = None

    # ---- inputs --------------------------------------------------------------------------
    def set_measurement(self, q: Sequence[float], dq: Sequence[float]) -> None:
        """Latest encoder reading (rad, rad/s); quantised to counts as the real encoders are."""
        res = self.config.resolution
        self.q = [float(x) for x in q]
        self.counts = [max(-(2**31), min(2**31 - 1, round(x / res))) for x in self.q]
        self.dq = [max(-3e38, min(3e38, float(x))) for x in dq]

    def on_bad_frame(self, n: int = 1) -> None:
        """The receiver dropped ``n`` frames (CRC or header error)."""
        if n > 0:
            self.rx_bad_frames += n
            self._rx_error = True

    def on_frame(self, msg: Message, now: float) -> list[bytes]:
        """Handle one valid host frame; return the reply frame(s)."""
        self._last_rx_seq = msg.seq
        handler = {
            MsgType.HELLO: self._hello,
            MsgType.ENABLE: self._enable,
            MsgType.DISABLE: self._disable,
            MsgType.TORQUE: self._torque,
            MsgType.HEARTBEAT: self._heartbeat,
            MsgType.ESTOP: self._estop,
            MsgType.ESTOP_CLEAR: self._estop_clear,
        }.get(msg.type)
        if handler is None:  # an MCU -> host type sent to the MCU: ignore, as firmware would
            return []
        return handler(msg, now)

    def plant_fault(self, now: float) -> list[bytes]:
        """Emulator only: the simulated plant raised; treat it as a latched fault."""
        return self._trip(Fault.PLANT, now)

    # ---- the 1 kHz tick ------------------------------------------------------------------
    def tick(self, now: float) -> list[bytes]:
        """Timer interrupt: e-stop input, drive alarms, hard limits, the torque watchdog."""
        cfg = self.config
        out: list[bytes] = []
        if self.estop_button and not self.faults & Fault.ESTOP_BUTTON:
            self.faults |= Fault.ESTOP_BUTTON
            self._enter_estop()
            out.append(self._state_frame(Reply.EVENT, now))
        for i, alarm in enumerate(self.drive_alarm):
            bit = Fault(int(Fault.DRIVE_ALARM_1) << i)
            if alarm and not self.faults & bit:
                out += self._trip(bit, now)
        if self.state == McuState.ENABLED:
            if any(not cfg.hard_lower <= x <= cfg.hard_upper for x in self.q):
                out += self._trip(Fault.JOINT_LIMIT, now)
            elif any(abs(v) > cfg.hard_velocity for v in self.dq):
                out += self._trip(Fault.OVERSPEED, now)
        if (
            self.state == McuState.ENABLED
            and self._armed
            and now - self._last_cmd_time > cfg.watchdog_periods * cfg.control_dt
        ):
            self.watchdog_trips += 1
            self.watchdog_latencies.append(now - self._last_cmd_time)
            out += self._trip(Fault.WATCHDOG, now)
        return out

    # ---- handlers ------------------------------------------------------------------------
    def _hello(self, msg: Message, now: float) -> list[bytes]:
        cfg = self.config
        if msg.version != cfg.version:
            reply = Reply.VERSION_MISMATCH
        elif msg.schema_hash != cfg.schema_hash:
            reply = Reply.SCHEMA_MISMATCH
        elif msg.control_period_us != cfg.period_us:
            reply = Reply.PERIOD_MISMATCH
        else:
            reply = Reply.OK
        # A new host session never inherits an enabled drive.
        if self.state in (McuState.IDLE, McuState.DISABLED, McuState.ENABLED):
            self._zero()
            self.state = McuState.DISABLED if reply == Reply.OK else McuState.IDLE
        self._last_torque_seq = None
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        return [
            encode(
                MsgType.HELLO_ACK,
                self._tx_seq,
                echo_seq=msg.seq,
                version=cfg.version,
                schema_hash=cfg.schema_hash,
                control_period_us=cfg.period_us,
                watchdog_periods=cfg.watchdog_periods,
                n_joints=N_JOINTS,
                encoder_bits=cfg.encoder_bits,
                mcu_state=int(self.state),
                reply=int(reply),
                torque_limit=cfg.torque_limit,
                fault_flags=int(self.faults),
                mcu_time_us=self._time_us(now),
            )
        ]

    def _enable(self, msg: Message, now: float) -> list[bytes]:
        if self.state == McuState.DISABLED:
            self._zero()
            self.state = McuState.ENABLED
            self._armed = False  # armed by the first fresh TORQUE
            self._last_torque_seq = None
            reply = Reply.OK
        elif self.state == McuState.ENABLED:
            reply = Reply.OK
        elif self.state == McuState.IDLE:
            reply = Reply.REFUSED_STATE
        else:
            reply = Reply.REFUSED_FAULT
        return [self._state_frame(reply, now)]

    def _disable(self, msg: Message, now: float) -> list[bytes]:
        reply = Reply.OK
        if self.state == McuState.ENABLED:
            self._zero()
            self.state = McuState.DISABLED
        elif self.state == McuState.FAULT:
            # Acknowledge: clear the latched faults whose cause is gone.
            still = Fault(0)
            for i, alarm in enumerate(self.drive_alarm):
                if alarm:
                    still |= Fault(int(Fault.DRIVE_ALARM_1) << i)
            self.faults = (self.faults & ~LATCHED_FAULTS) | still
            if still:
                reply = Reply.REFUSED_FAULT
            else:
                self.state = McuState.DISABLED
        elif self.state == McuState.ESTOP:
            reply = Reply.REFUSED_FAULT
        return [self._state_frame(reply, now)]

    def _torque(self, msg: Message, now: float) -> list[bytes]:
        if self.state != McuState.ENABLED:
            idle = self.state in (McuState.IDLE, McuState.DISABLED)
            reply = Reply.REFUSED_STATE if idle else Reply.REFUSED_FAULT
            return [self._state_frame(reply, now)]
        tau = msg.tau
        if not all(math.isfinite(x) for x in tau):
            out = self._trip(Fault.BAD_COMMAND, now, event=False)
            return [self._state_frame(Reply.BAD_VALUE, now), *out]
        if self._last_torque_seq is not None and not seq_newer(msg.seq, self._last_torque_seq):
            return [self._state_frame(Reply.STALE_SEQ, now)]
        limit = self.config.torque_limit
        self._clamped = any(abs(x) > limit for x in tau)
        self.applied = [max(-limit, min(limit, x)) for x in tau]
        self._last_torque_seq = msg.seq
        self._last_cmd_time = now
        self._armed = True
        self.torque_commands += 1
        return [self._state_frame(Reply.OK, now)]

    def _heartbeat(self, msg: Message, now: float) -> list[bytes]:
        return [self._state_frame(Reply.OK, now)]  # never feeds the torque watchdog

    def _estop(self, msg: Message, now: float) -> list[bytes]:
        self.faults |= Fault.ESTOP_HOST
        try:
            self.last_estop_reason = EstopReason(msg.reason)
        except ValueError:
            self.last_estop_reason = None
        self._enter_estop()
        return [self._state_frame(Reply.OK, now)]

    def _estop_clear(self, msg: Message, now: float) -> list[bytes]:
        if self.state != McuState.ESTOP:
            return [self._state_frame(Reply.OK, now)]
        if self.estop_button:
            return [self._state_frame(Reply.ESTOP_ACTIVE, now)]
        self.faults &= ~ESTOP_FAULTS
        self.state = McuState.FAULT if self.faults & LATCHED_FAULTS else McuState.DISABLED
        return [self._state_frame(Reply.OK, now)]

    # ---- helpers -------------------------------------------------------------------------
    def _zero(self) -> None:
        self.applied = [0.0] * N_JOINTS
        self._clamped = False
        self._armed = False

    def _enter_estop(self) -> None:
        self._zero()
        self.state = McuState.ESTOP

    def _trip(self, bit: Fault, now: float, event: bool = True) -> list[bytes]:
        self.faults |= bit
        if self.state == McuState.ESTOP:
            return []  # already at zero torque; the flag is recorded
        self._zero()
        self.state = McuState.FAULT
        return [self._state_frame(Reply.EVENT, now)] if event else []

    def _time_us(self, now: float) -> int:
        return int((now - self.t0) * 1e6) & 0xFFFFFFFF

    def flags(self) -> int:
        """Latched faults plus the live bits, as sent in STATE."""
        flags = int(self.faults)
        if self._clamped:
            flags |= Fault.TORQUE_CLAMPED
        if self._rx_error:
            flags |= Fault.RX_ERROR
        return flags

    def _state_frame(self, reply: Reply, now: float) -> bytes:
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        frame = encode(
            MsgType.STATE,
            self._tx_seq,
            mcu_time_us=self._time_us(now),
            echo_seq=self._last_rx_seq,
            mcu_state=int(self.state),
            reply=int(reply),
            fault_flags=self.flags(),
            rx_bad_frames=self.rx_bad_frames & 0xFFFF,
            counts=self.counts,
            dq=self.dq,
            tau_applied=self.applied,
        )
        self._rx_error = False
        return frame


__all__ = ["Mcu", "McuConfig"]
