"""The host adapter: :class:`SerialBackend`, the rig as a delta4 ``Backend``.

Lifecycle (ros2_control-like)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE
    INACTIVE --clear_estop() / acknowledge_faults()--> INACTIVE
    ACTIVE --error in step() (e-stop sent)--> ERROR --reconnect()--> INACTIVE
    any --close() (e-stop sent)--> UNCONFIGURED

``step`` is refused unless ACTIVE; nothing ever re-activates by itself (``reconnect`` stops at
INACTIVE, and the MCU disables its drives on every new handshake). ``reset(q, dq, pose)``
cannot teleport a real robot: it configures if needed, checks that the measured joints are
within ``reset_tolerance`` rad of ``q`` (``None`` skips the check; ``dq`` and ``pose`` are not
checked), then activates, acknowledging a watchdog trip of the idle time between episodes.

``step`` runs at the control rate in real time: it sleeps, then spins, to the next period
boundary, sends the torque (after the shared safety layer), and waits up to ``reply_timeout``
for the STATE answering it. A reply lost on the link is not an error (the state stays one period
old); no valid frame for ``timeout`` s of commands is (a dead link). :meth:`timing_stats`
reports it all. The joint state after ``step(tau_k)`` is the MCU's encoder sample taken when
tau_k was applied, i.e. one period behind the simulators' convention (docs/protocol.md, 7).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import enum
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from delta4_env.backends.base import Backend, Episode, PlantConfig, check_torque
from delta4_env.description import RobotDescription
from delta4_env.errors import BackendError
from delta4_env.hardware.link import LinkError, SerialLink
from delta4_env.hardware.protocol import (
    ESTOP_FAULTS,
    LATCHED_FAULTS,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    EstopReason,
    Fault,
    McuState,
    Message,
    MsgType,
    Reply,
    describe_faults,
    encode,
    host_parser,
    seq_newer,
)
from delta4_env.hardware.timing import LoopClock
from delta4_env.safety import SafetyLimits


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"


@dataclasses.dataclass(frozen=True)
class McuInfo:
    """What the MCU announced in its HELLO_ACK."""

    version: int
    schema_hash: int
    control_period_us: int
    watchdog_periods: int
    n_joints: int
    encoder_bits: int
    torque_limit: float


def _reply_name(code: int) -> str:
    try:
        return Reply(code).name
    except ValueError:
        return f"0x{code:02x}"


class SerialBackend(Backend):
    """The real rig (or its emulator) behind a serial port. Not thread-safe."""

    name = "serial"
    simulated = False
    argument = "port"
    usage = "serial:PORT"

    def __init__(
        self,
        plant: PlantConfig,
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        port: str,
        render_mode: str | None = None,
        timeout: float = 0.1,
        baudrate: int = 2_000_000,
        reset_tolerance: float | None = 0.05,
        approach_speed: float | None = 0.3,
        clear_estop: bool = False,
        torque_scale: float = 1.0,
        reply_timeout: float | None = None,
        handshake_timeout: float = 1.0,
        spin: float = 3e-4,
        busy_wait: bool = False,
        history: int = 200_000,
    ) -> None:
        super().__init__(plant, control_dt, substeps, render_mode=render_mode)
        if substeps != 1:
            raise ValueError("the serial backend has no substeps (the MCU runs its own loop)")
        if render_mode == "rgb_array":
            raise ValueError("the serial backend cannot render: use render_mode=None")
        description = plant.description
        if not (math.isfinite(timeout) and timeout > control_dt):
            raise ValueError(f"timeout must exceed control_dt ({control_dt} s), got {timeout!r}")
        self.port = port
        self.timeout = float(timeout)
        self.reset_tolerance = reset_tolerance
        if approach_speed is not None and not (
            math.isfinite(approach_speed) and approach_speed > 0
        ):
            raise ValueError(f"approach_speed must be > 0 rad/s or None, got {approach_speed!r}")
        self.approach_speed = approach_speed
        self._clear_estop_at_reset = bool(clear_estop)
        self.reply_timeout = 0.6 * self.control_dt if reply_timeout is None else reply_timeout
        self.handshake_timeout = max(float(handshake_timeout), self.timeout)
        self.busy_wait = bool(busy_wait)
        self.safety = SafetyLimits.from_description(description, torque_scale=torque_scale)
        self._link = SerialLink(port, baudrate)
        self._parser = host_parser()
        self._state = Lifecycle.UNCONFIGURED
        self._seq = 0
        self.info: McuInfo | None = None
        self.last_error: str | None = None
        # latest MCU report
        self._q = np.zeros(4)
        self._dq = np.zeros(4)
        self._tau_applied = np.zeros(4)
        self.mcu_state = McuState.IDLE
        self.fault_flags = 0
        self.mcu_time_us = 0
        self.mcu_rx_bad_frames = 0
        self.safety_flags = 0
        self._mcu_seq: int | None = None
        # first frame sent since the last valid frame received: the dead-link clock starts here,
        # so that a host that was itself descheduled does not blame the link
        self._unanswered_since: float | None = None
        #: MCU-side events (unsolicited STATEs): (mcu_time_us, state, fault_flags), newest last
        self.mcu_events: collections.deque[tuple[int, McuState, int]] = collections.deque(
            maxlen=100
        )
        #: MCU clock (us) at which the last TORQUE was applied (from its STATE reply)
        self.last_command_mcu_time_us: int | None = None
        self.clock = LoopClock(self.control_dt, spin, history)
        self.steps = 0
        self.missed_replies = 0
        self.mcu_frames_lost = 0

    @classmethod
    def from_port(
        cls,
        port: str,
        description: RobotDescription | None = None,
        control_dt: float = 1e-3,
        **options: Any,
    ) -> SerialBackend:
        """The rig on ``port`` described by ``description`` (default: the shipped one)."""
        from delta4_env.description import load

        desc = load() if description is None else description
        return cls(PlantConfig(desc), control_dt, port=port, **options)

    # ---- lifecycle -----------------------------------------------------------------------
    @property
    def state(self) -> Lifecycle:
        return self._state

    def configure(self) -> None:
        """Open the port and handshake (version, schema hash, period): UNCONFIGURED -> INACTIVE."""
        if self._state in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            return
        if self._state == Lifecycle.ERROR:
            raise BackendError("configure() refused in ERROR: call reconnect()")
        # warm the safety layer up (it may JIT-compile on its first call): not inside step()
        self.safety.limit(np.zeros(4), np.zeros(4), np.zeros(4))
        self._link.open()
        self._parser.reset()
        self._mcu_seq = None
        self._unanswered_since = None
        try:
            self._handshake()
            self._poll()
        except BaseException:
            self._link.close()
            raise
        self._state = Lifecycle.INACTIVE

    def _handshake(self) -> None:
        ours = {"version": PROTOCOL_VERSION, "schema_hash": SCHEMA_HASH}
        period_us = round(self.control_dt * 1e6)
        ack = self._request(
            MsgType.HELLO,
            lambda m: m.type == MsgType.HELLO_ACK,
            self.handshake_timeout,
            retry=0.05,
            what="HELLO_ACK",
            control_period_us=period_us,
            **ours,
        )
        reply = ack.reply
        if reply == Reply.VERSION_MISMATCH or ack.version != PROTOCOL_VERSION:
            raise BackendError(
                f"protocol version mismatch on {self.port}: host speaks v{PROTOCOL_VERSION}, "
                f"MCU v{ack.version}: flash matching firmware"
            )
        if reply == Reply.SCHEMA_MISMATCH or ack.schema_hash != SCHEMA_HASH:
            raise BackendError(
                f"protocol schema mismatch on {self.port}: host 0x{SCHEMA_HASH:08X}, MCU "
                f"0x{ack.schema_hash:08X} (same version, other message layout): rebuild one side"
            )
        if reply == Reply.PERIOD_MISMATCH:
            raise BackendError(
                f"control period mismatch on {self.port}: host {period_us} us, "
                f"MCU {ack.control_period_us} us"
            )
        if reply != Reply.OK:
            raise BackendError(
                f"MCU on {self.port} refused the handshake (reply {_reply_name(reply)})"
            )
        if ack.n_joints != 4:
            raise BackendError(f"MCU on {self.port} drives {ack.n_joints} joints, expected 4")
        if ack.encoder_bits != self.description.encoder_bits:
            raise BackendError(
                f"encoder resolution mismatch: MCU {ack.encoder_bits} bits, description "
                f"{self.description.encoder_bits} bits"
            )
        self.info = McuInfo(
            ack.version,
            ack.schema_hash,
            ack.control_period_us,
            ack.watchdog_periods,
            ack.n_joints,
            ack.encoder_bits,
            ack.torque_limit,
        )

    def activate(self) -> None:
        """Enable the drives: INACTIVE -> ACTIVE. Refused while an e-stop is latched.

        A watchdog trip alone (the host idle between episodes) is acknowledged on the way; any
        other latched fault refuses: see why, then :meth:`acknowledge_faults`.
        """
        if self._state == Lifecycle.ACTIVE:
            return
        self._require(Lifecycle.INACTIVE, "activate()")
        st = self._poll()
        if st.mcu_state == McuState.ESTOP:
            raise BackendError(
                "activate() refused: e-stop latched on the MCU "
                f"({describe_faults(self.fault_flags)}): make the rig safe, then call "
                "clear_estop() (CLI: --clear-estop)"
            )
        if st.mcu_state == McuState.FAULT:
            latched = st.fault_flags & LATCHED_FAULTS
            if latched & ~Fault.WATCHDOG:
                raise BackendError(
                    f"activate() refused: MCU fault latched ({describe_faults(latched)}): find "
                    "the cause, then call acknowledge_faults()"
                )
            st = self.acknowledge_faults()
        if st.mcu_state == McuState.IDLE:
            raise BackendError("activate() refused: the MCU lost the session, call reconnect()")
        st = self._command(MsgType.ENABLE)
        if st.mcu_state != McuState.ENABLED:
            raise BackendError(
                f"MCU refused ENABLE (state {McuState(st.mcu_state).name}, reply "
                f"{_reply_name(st.reply)}, faults {describe_faults(st.fault_flags)})"
            )
        self._state = Lifecycle.ACTIVE
        self.clock.restart()

    def acknowledge_faults(self) -> Message:
        """Acknowledge latched MCU faults whose cause is gone (DISABLE in FAULT); INACTIVE only."""
        self._require(Lifecycle.INACTIVE, "acknowledge_faults()")
        st = self._command(MsgType.DISABLE)
        if st.mcu_state != McuState.DISABLED:
            raise BackendError(
                f"MCU fault not cleared ({describe_faults(st.fault_flags)}, state "
                f"{McuState(st.mcu_state).name}): its cause is still present"
            )
        return st

    def deactivate(self) -> None:
        """Disable the drives (zero torque): ACTIVE -> INACTIVE."""
        if self._state == Lifecycle.INACTIVE:
            return
        self._require(Lifecycle.ACTIVE, "deactivate()")
        try:
            self._command(MsgType.DISABLE)
        except BaseException as exc:
            self._fail(exc)
            raise
        self._state = Lifecycle.INACTIVE

    def reconnect(self) -> None:
        """Close and reopen the port and handshake again. Ends INACTIVE, never ACTIVE."""
        self._link.close()
        self._state = Lifecycle.UNCONFIGURED
        self.configure()

    def estop(self, reason: EstopReason = EstopReason.OPERATOR) -> None:
        """Latch the MCU's e-stop (zero torque, drives off) and wait for it to confirm."""
        if not self._link.is_open:
            raise BackendError("estop(): the serial port is not open")
        self._send_estop(reason)
        st = self._poll()
        if st.mcu_state != McuState.ESTOP:
            raise BackendError(f"MCU did not confirm the e-stop (state {st.mcu_state})")
        if self._state == Lifecycle.ACTIVE:
            self._state = Lifecycle.INACTIVE

    def clear_estop(self) -> None:
        """Explicitly clear a latched e-stop (the MCU then sits DISABLED; activate() next)."""
        self._require(Lifecycle.INACTIVE, "clear_estop()")
        st = self._command(MsgType.ESTOP_CLEAR)
        if st.reply == Reply.ESTOP_ACTIVE:
            raise BackendError("clear_estop() refused: the e-stop button is still pressed")
        if st.mcu_state == McuState.ESTOP:
            raise BackendError(
                f"clear_estop() failed: MCU still in ESTOP (reply {_reply_name(st.reply)})"
            )

    def close(self) -> None:
        """Send an e-stop and close the port. A second call is a no-op."""
        if self._link.is_open:
            with contextlib.suppress(BackendError):
                self._send_estop(EstopReason.HOST_CLOSE, confirm=0.05)
        self._link.close()
        self._state = Lifecycle.UNCONFIGURED

    def __enter__(self) -> SerialBackend:
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- Backend API ---------------------------------------------------------------------
    def _reset(self, episode: Episode) -> None:
        """Check the robot is near ``q`` (it cannot be placed there), then activate."""
        q = episode.q
        if self._state == Lifecycle.ERROR:
            raise BackendError(f"reset() refused in ERROR ({self.last_error}): call reconnect()")
        self.configure()
        was_active = self._state == Lifecycle.ACTIVE
        st = self._poll()
        if self._clear_estop_at_reset and st.mcu_state == McuState.ESTOP and not was_active:
            self.clear_estop()  # the operator said the rig is safe (--clear-estop), once
            self._clear_estop_at_reset = False
            st = self._poll()
        if self.reset_tolerance is not None:
            q = np.asarray(q, dtype=float)
            gap = np.abs(self._q - q)
            if np.any(gap > self.reset_tolerance) and self.approach_speed is not None:
                if was_active and st.mcu_state != McuState.ENABLED:
                    self._state = Lifecycle.INACTIVE
                if self._state != Lifecycle.ACTIVE:
                    self.activate()
                self.approach(q)
                gap = np.abs(self._q - q)
            if np.any(gap > self.reset_tolerance):
                if was_active:
                    self.deactivate()
                raise BackendError(
                    "reset(): the hardware cannot teleport: joints are at "
                    f"{np.degrees(self._q).round(2).tolist()} deg, the episode starts at "
                    f"{np.degrees(q).round(2).tolist()} deg (tolerance "
                    f"{math.degrees(self.reset_tolerance):.2f} deg): move the robot there first, "
                    "or pass reset_tolerance=None"
                )
        if was_active and st.mcu_state != McuState.ENABLED:
            self._state = Lifecycle.INACTIVE  # e.g. the watchdog tripped between episodes
        self.activate()
        self.clock.restart()

    def approach(self, q_target: np.ndarray, settle: float = 0.5) -> None:
        """Move the joints to ``q_target`` under closed-loop joint PID at ``approach_speed``.

        A minimum-jerk ramp in joint space from where the robot is, then ``settle`` s of holding;
        every command goes through :meth:`step` (safety layer, timing, watchdog). This is how a
        real rig reaches an episode's start: it cannot be placed there.
        """
        q_target = np.asarray(q_target, dtype=float)
        if q_target.shape != (4,) or not np.all(np.isfinite(q_target)):
            raise ValueError(f"approach target must be 4 finite angles, got {q_target!r}")
        speed = self.approach_speed or 0.3
        q0 = self._q.copy()
        duration = max(0.2, float(np.max(np.abs(q_target - q0))) / speed)
        dt = self.control_dt
        kp, kd, ki = 60.0, 1.5, 300.0  # N*m/rad, N*m*s/rad, N*m/(rad*s): gentle, gravity via I
        integral = np.zeros(4)
        steps = round((duration + settle) / dt)
        for k in range(steps):
            s = min(1.0, k * dt / duration)
            blend = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)  # minimum jerk
            error = q0 + blend * (q_target - q0) - self._q
            integral = np.clip(integral + error * dt, -0.01, 0.01)
            self.step(kp * error - kd * self._dq + ki * integral)

    def step(self, tau: Any) -> None:
        """Refuse a bad command before anything is sent (the contract), and, this being a real
        robot, treat it as a host fault: e-stop, ERROR (nothing re-activates by itself)."""
        try:
            tau = check_torque(tau)
        except ValueError as exc:
            if self._state == Lifecycle.ACTIVE:
                self._fail(exc)
            raise
        self._step(tau)

    def _step(self, tau: np.ndarray) -> None:
        """Send ``tau`` (N*m) at the next period boundary; the joint state is the MCU's reply.

        Refused (BackendError) unless ACTIVE. Any exception in here sends an e-stop and leaves
        the backend in ERROR.
        """
        if self._state != Lifecycle.ACTIVE:
            raise BackendError(
                f"step() refused: backend is {self._state.name}, not ACTIVE "
                "(call activate() or reset())"
            )
        try:
            self._send_torque(tau)
        except BaseException as exc:
            self._fail(exc)
            raise

    def _send_torque(self, tau: np.ndarray) -> None:
        cmd = np.asarray(tau, dtype=float)
        if cmd.shape != (4,):
            raise BackendError(f"torque command must have shape (4,), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            raise BackendError(f"non-finite torque command {cmd.tolist()} refused before sending")
        safe, self.safety_flags = self.safety.limit(cmd, self._q, self._dq)
        if not np.all(np.isfinite(safe)):  # defence in depth: nothing non-finite on the wire
            raise BackendError(f"safety layer returned non-finite torque {safe!r}")
        t_send = self.clock.wait()
        seq = self._send(MsgType.TORQUE, tau=safe.tolist())
        reply = self._await(
            lambda m: m.type == MsgType.STATE and m.echo_seq == seq,
            t_send + self.reply_timeout,
            busy=self.busy_wait,
        )
        now = time.perf_counter()
        if reply is None:
            self.missed_replies += 1
            since = self._unanswered_since
            if since is not None and now - since > self.timeout:
                raise LinkError(
                    f"serial link {self.port}: no valid frame from the MCU for "
                    f"{(now - since) * 1e3:.0f} ms of commands (timeout "
                    f"{self.timeout * 1e3:.0f} ms): link dead or MCU hung"
                )
        else:
            self.clock.rtts.append(now - t_send)
            if reply.reply == Reply.OK:
                self.last_command_mcu_time_us = reply.mcu_time_us
            if reply.reply not in (Reply.OK, Reply.STALE_SEQ):
                raise BackendError(
                    f"MCU refused TORQUE: reply {_reply_name(reply.reply)}, state "
                    f"{McuState(reply.mcu_state).name}, faults {describe_faults(reply.fault_flags)}"
                )
        if self.mcu_state != McuState.ENABLED:
            raise BackendError(
                f"MCU left ENABLED: state {self.mcu_state.name}, faults "
                f"{describe_faults(self.fault_flags)}"
                + (" (host loop stalled?)" if self.fault_flags & Fault.WATCHDOG else "")
            )
        self.steps += 1

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest measured (q, dq), rad and rad/s (polled from the MCU unless ACTIVE)."""
        if self._state == Lifecycle.UNCONFIGURED:
            raise BackendError("joint_state(): backend not configured")
        if self._state == Lifecycle.INACTIVE:
            self._poll()
        return self._q.copy(), self._dq.copy()

    @property
    def applied_torque(self) -> np.ndarray:
        """What the MCU reports it outputs to the drives (N*m)."""
        return self._tau_applied.copy()

    def watchdog_latency_mcu(self) -> float | None:
        """Last command -> the MCU's watchdog trip, in s on the MCU's clock (None if no trip)."""
        if self.last_command_mcu_time_us is None:
            return None
        for t_us, _, flags in reversed(self.mcu_events):
            if flags & Fault.WATCHDOG:
                return ((t_us - self.last_command_mcu_time_us) & 0xFFFFFFFF) * 1e-6
        return None

    def timing_stats(self, watchdog_periods: int | None = None) -> dict[str, Any]:
        """Loop timing since construction (ms): the period between commands and the round trip
        (p50/p99/max), the lateness of each command after its boundary; ``overruns``: steps
        entered more than 5 % of a period after their boundary (the loop re-anchors after a
        whole missed period); ``missed_replies``: STATEs not back within ``reply_timeout``;
        ``gaps_over_watchdog``: periods longer than ``watchdog_periods`` control periods (default:
        the MCU's N), each of which trips the MCU's watchdog."""
        n = watchdog_periods or (self.info.watchdog_periods if self.info else 5)
        stats = self.clock.stats(n * self.control_dt)
        stats.update(
            {
                "steps": self.steps,
                "watchdog_periods": n,
                "missed_replies": self.missed_replies,
                "host_bad_frames": self._parser.stats.bad_frames,
                "mcu_bad_frames": self.mcu_rx_bad_frames,
                "mcu_frames_lost": self.mcu_frames_lost,
            }
        )
        return stats

    @property
    def overruns(self) -> int:
        return self.clock.overruns

    # ---- internals -----------------------------------------------------------------------
    def _require(self, state: Lifecycle, what: str) -> None:
        if self._state != state:
            hint = {
                Lifecycle.UNCONFIGURED: "call configure() first",
                Lifecycle.ERROR: f"call reconnect() ({self.last_error})",
                Lifecycle.ACTIVE: "call deactivate() first",
                Lifecycle.INACTIVE: "call activate() first",
            }[self._state]
            raise BackendError(f"{what} refused: backend is {self._state.name}: {hint}")

    def _fail(self, exc: BaseException) -> None:
        self.last_error = f"{type(exc).__name__}: {exc}"
        self._state = Lifecycle.ERROR
        reason = (
            EstopReason.HOST_FAULT if isinstance(exc, BackendError) else EstopReason.HOST_EXCEPTION
        )
        with contextlib.suppress(BackendError):
            self._send_estop(reason, confirm=0.02)

    def _send_estop(self, reason: EstopReason, confirm: float = 0.0) -> None:
        """Three ESTOP frames back to back: one lost or corrupted frame must not cancel it.

        With ``confirm`` > 0, wait up to that long (s) for a STATE showing the e-stop.
        """
        for _ in range(3):
            self._send(MsgType.ESTOP, reason=int(reason))
        if confirm > 0:
            self._await(
                lambda m: m.type == MsgType.STATE and m.mcu_state == McuState.ESTOP,
                time.perf_counter() + confirm,
            )

    def _send(self, type_: MsgType, **fields: Any) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        frame = encode(type_, self._seq, **fields)
        now = time.perf_counter()
        self._link.write(frame, now + self.timeout)
        if self._unanswered_since is None:
            self._unanswered_since = now
        return self._seq

    def _process(self, msg: Message) -> None:
        self._unanswered_since = None
        if msg.type != MsgType.STATE:
            return
        if self._mcu_seq is not None:
            if not seq_newer(msg.seq, self._mcu_seq):
                return  # an older report arriving late: keep the newer one
            self.mcu_frames_lost += ((msg.seq - self._mcu_seq) & 0xFFFF) - 1
        self._mcu_seq = msg.seq
        self._q = np.asarray(msg.counts, dtype=float) * self.description.encoder_resolution
        self._dq = np.asarray(msg.dq, dtype=float)
        self._tau_applied = np.asarray(msg.tau_applied, dtype=float)
        try:
            self.mcu_state = McuState(msg.mcu_state)
        except ValueError:
            self.mcu_state = McuState.FAULT
        self.fault_flags = msg.fault_flags
        self.mcu_time_us = msg.mcu_time_us
        self.mcu_rx_bad_frames = msg.rx_bad_frames
        if msg.reply == Reply.EVENT:
            self.mcu_events.append((msg.mcu_time_us, self.mcu_state, msg.fault_flags))
        if msg.fault_flags & ESTOP_FAULTS and self.mcu_state != McuState.ESTOP:
            self.mcu_state = McuState.ESTOP  # defensive: trust the flag over the state byte

    def _await(
        self, match: Callable[[Message], bool], deadline: float, busy: bool = False
    ) -> Message | None:
        """Process incoming frames until one matches or ``deadline`` passes.

        ``busy`` polls instead of blocking in select (no wake-up latency, one core busy).
        """
        while True:
            if busy:
                data = self._link.read(0.0)
                if not data:
                    if time.perf_counter() >= deadline:
                        return None
                    continue
            else:
                data = self._link.read(deadline)
                if not data:
                    return None
            found = None
            for msg in self._parser.feed(data):
                self._process(msg)
                if found is None and match(msg):
                    found = msg
            if found is not None:
                return found

    def _request(
        self,
        type_: MsgType,
        match: Callable[[Message], bool],
        timeout: float,
        retry: float,
        what: str,
        **fields: Any,
    ) -> Message:
        """Send, retransmitting every ``retry`` s, until a matching reply or ``timeout``."""
        end = time.perf_counter() + timeout
        while True:
            seq = self._send(type_, **fields)
            wait = min(end, time.perf_counter() + retry)
            reply = self._await(lambda m, s=seq: match(m) and m.echo_seq == s, wait)
            if reply is not None:
                return reply
            if time.perf_counter() >= end:
                raise LinkError(
                    f"serial link {self.port}: no {what} from the MCU within "
                    f"{timeout * 1e3:.0f} ms (is the firmware running? right port?)"
                )

    def _command(self, type_: MsgType) -> Message:
        return self._request(
            type_,
            lambda m: m.type == MsgType.STATE,
            self.timeout,
            retry=max(0.01, 5 * self.control_dt),
            what=f"reply to {type_.name}",
        )

    def _poll(self) -> Message:
        """HEARTBEAT -> a fresh STATE (never feeds the torque watchdog)."""
        return self._command(MsgType.HEARTBEAT)
