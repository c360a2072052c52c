"""The host's end of the protocol: frames out, MCU reports in, requests with retransmission.

:class:`McuChannel` owns the serial port (:mod:`.link`), the host's SEQ counter and the receiver;
it keeps the MCU's latest report (joint state, state, flags, its clock) and every counter a
user needs to trust a run (:meth:`McuChannel.counters`). :class:`~.host.SerialBackend` drives it;
it knows nothing of lifecycles or episodes.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from delta4_env.backends.serial.link import LinkError, SerialLink
from delta4_env.backends.serial.protocol import (
    ESTOP_FAULTS,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    EstopReason,
    Fault,
    McuState,
    Message,
    MsgType,
    Reply,
    encode,
    host_parser,
    seq_newer,
)
from delta4_env.errors import BackendError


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
    hold_timeout_periods: int = 0  # v4: the hold's watchdog
    brake: bool = False  # the drives have holding brakes
    brake_release_ms: int = 0  # servo-on -> released
    brake_engage_ms: int = 0
    simulated: bool = False  # the plant behind the MCU is a simulation
    plant_hash: int = 0  # 32-bit hash of the plant's specification (0: the real rig)
    plant_label: str = ""  # "real rig", or what the emulator simulates


def reply_name(code: int) -> str:
    try:
        return Reply(code).name
    except ValueError:
        return f"0x{code:02x}"


class McuChannel:
    """One serial port to one MCU. Not thread-safe."""

    def __init__(self, port: str, baudrate: int, timeout: float, resolution: float) -> None:
        self.port = port
        self.timeout = float(timeout)
        self.resolution = float(resolution)  # rad per wire count
        self.link = SerialLink(port, baudrate)
        self.parser = host_parser()
        self.seq = 0
        # the MCU's latest report
        self.q = np.zeros(4)
        self.dq = np.zeros(4)
        self.tau_applied = np.zeros(4)
        self.mcu_state = McuState.IDLE
        self.fault_flags = 0
        self.mcu_time_us = 0
        self.mcu_rx_bad_frames = 0  # as reported (u16, wrapping)
        self._mcu_seq: int | None = None
        # first frame sent since the last valid frame received: the dead-link clock starts here,
        # so that a host that was itself descheduled does not blame the link
        self.unanswered_since: float | None = None
        #: MCU-side events (unsolicited STATEs): (mcu_time_us, state, fault_flags), newest last
        self.events: collections.deque[tuple[int, McuState, int]] = collections.deque(maxlen=100)
        # counters
        self.frames_sent = 0
        self.frames_received = 0
        self.retries = 0
        self.mcu_frames_lost = 0
        self.mcu_bad_total = 0  # rx_bad_frames unwrapped since the channel opened
        self._mcu_bad_last: int | None = None
        self.watchdog_trips = 0
        #: SEQ of the last TORQUE sent, and the MCU time at which an OK reply said it applied it
        self.torque_seqs: collections.deque[int] = collections.deque(maxlen=64)
        self.torque_applied_us: int | None = None
        #: called with every valid MCU frame (the on-board run collects its REPORTs here)
        self.on_message: Callable[[Message], None] | None = None

    # ---- port ------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.link.is_open

    def open(self) -> None:
        self.link.open()
        self.parser.reset()
        self._mcu_seq = None
        self._mcu_bad_last = None
        self.unanswered_since = None

    def close(self) -> None:
        self.link.close()

    # ---- frames ------------------------------------------------------------------------------
    def send(self, type_: MsgType, **fields: Any) -> int:
        """Send one frame; return its SEQ."""
        self.seq = (self.seq + 1) & 0xFFFF
        frame = encode(type_, self.seq, **fields)
        now = time.perf_counter()
        self.link.write(frame, now + self.timeout)
        self.frames_sent += 1
        if self.unanswered_since is None:
            self.unanswered_since = now
        return self.seq

    def send_estop(self, reason: EstopReason, confirm: float = 0.0) -> None:
        """Three ESTOP frames back to back: one lost or corrupted frame must not cancel it.

        With ``confirm`` > 0, wait up to that long (s) for a STATE showing the e-stop.
        """
        for _ in range(3):
            self.send(MsgType.ESTOP, reason=int(reason))
        if confirm > 0:
            self.await_frame(
                lambda m: m.type == MsgType.STATE and m.mcu_state == McuState.ESTOP,
                time.perf_counter() + confirm,
            )

    def process(self, msg: Message) -> None:
        """Take in one valid MCU frame."""
        self.unanswered_since = None
        self.frames_received += 1
        if self.on_message is not None:
            self.on_message(msg)
        if msg.type == MsgType.HELLO_ACK:
            return
        if self._mcu_seq is not None:  # one SEQ counter for every MCU frame
            if not seq_newer(msg.seq, self._mcu_seq):
                return  # an older report arriving late: keep the newer one
            self.mcu_frames_lost += ((msg.seq - self._mcu_seq) & 0xFFFF) - 1
        self._mcu_seq = msg.seq
        if msg.type == MsgType.REPORT:  # a run's tick: state and flags (q is the run's business)
            self.mcu_state = McuState(msg.mcu_state) if msg.mcu_state <= 4 else McuState.FAULT
            self.fault_flags = msg.fault_flags
            self.mcu_time_us = msg.mcu_time_us
            return
        self.q = np.asarray(msg.counts, dtype=float) * self.resolution
        self.dq = np.asarray(msg.dq, dtype=float)
        self.tau_applied = np.asarray(msg.tau_applied, dtype=float)
        try:
            self.mcu_state = McuState(msg.mcu_state)
        except ValueError:
            self.mcu_state = McuState.FAULT
        prev_flags, self.fault_flags = self.fault_flags, msg.fault_flags
        self.mcu_time_us = msg.mcu_time_us
        if self._mcu_bad_last is not None:
            self.mcu_bad_total += (msg.rx_bad_frames - self._mcu_bad_last) & 0xFFFF
        self._mcu_bad_last = msg.rx_bad_frames
        self.mcu_rx_bad_frames = msg.rx_bad_frames
        if msg.reply == Reply.OK and msg.echo_seq in self.torque_seqs:
            self.torque_applied_us = msg.mcu_time_us  # also when the reply came late
        if msg.reply == Reply.EVENT:
            self.events.append((msg.mcu_time_us, self.mcu_state, msg.fault_flags))
            if msg.fault_flags & Fault.WATCHDOG and not prev_flags & Fault.WATCHDOG:
                self.watchdog_trips += 1  # once: the stop's later EVENTs carry the flag too
        if msg.fault_flags & ESTOP_FAULTS and self.mcu_state != McuState.ESTOP:
            self.mcu_state = McuState.ESTOP  # defensive: trust the flag over the state byte

    def await_frame(
        self, match: Callable[[Message], bool], deadline: float, busy: bool = False
    ) -> Message | None:
        """Process incoming frames until one matches or ``deadline`` passes.

        ``busy`` polls instead of blocking in select (no wake-up latency, one core busy).
        """
        while True:
            if busy:
                data = self.link.read(0.0)
                if not data:
                    if time.perf_counter() >= deadline:
                        return None
                    continue
            else:
                data = self.link.read(deadline)
                if not data:
                    return None
            found = None
            for msg in self.parser.feed(data):
                self.process(msg)
                if found is None and match(msg):
                    found = msg
            if found is not None:
                return found

    def request(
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
        sent: set[int] = set()  # a reply to any of the retransmissions will do
        while True:
            if sent:
                self.retries += 1
            sent.add(self.send(type_, **fields))
            wait = min(end, time.perf_counter() + retry)
            reply = self.await_frame(lambda m: match(m) and m.echo_seq in sent, wait)
            if reply is not None:
                return reply
            if time.perf_counter() >= end:
                raise LinkError(
                    f"serial link {self.port}: no {what} from the MCU within "
                    f"{timeout * 1e3:.0f} ms (is the firmware running? right port?)"
                )

    def command(self, type_: MsgType, retry: float, **fields: Any) -> Message:
        """A command answered by a STATE (ENABLE, DISABLE, HEARTBEAT, ESTOP_CLEAR)."""
        return self.request(
            type_,
            lambda m: m.type == MsgType.STATE,
            self.timeout,
            retry=retry,
            what=f"reply to {type_.name}",
            **fields,
        )

    def handshake(self, period_us: int, encoder_bits: int, timeout: float) -> McuInfo:
        """HELLO until a HELLO_ACK; refuse any mismatch with a message naming both sides."""
        ack = self.request(
            MsgType.HELLO,
            lambda m: m.type == MsgType.HELLO_ACK,
            timeout,
            retry=0.05,
            what="HELLO_ACK",
            version=PROTOCOL_VERSION,
            schema_hash=SCHEMA_HASH,
            control_period_us=period_us,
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
                f"MCU on {self.port} refused the handshake (reply {reply_name(reply)})"
            )
        if ack.n_joints != 4:
            raise BackendError(f"MCU on {self.port} drives {ack.n_joints} joints, expected 4")
        if ack.encoder_bits != encoder_bits:
            raise BackendError(
                f"encoder resolution mismatch: MCU {ack.encoder_bits} bits, description "
                f"{encoder_bits} bits"
            )
        return McuInfo(
            ack.version,
            ack.schema_hash,
            ack.control_period_us,
            ack.watchdog_periods,
            ack.n_joints,
            ack.encoder_bits,
            ack.torque_limit,
            ack.hold_timeout_periods,
            bool(ack.brake),
            ack.brake_release_ms,
            ack.brake_engage_ms,
            bool(ack.simulated),
            ack.plant_hash,
            ack.plant_label.rstrip(b"\0").decode("utf-8", "replace"),
        )

    def counters(self) -> dict[str, int]:
        """Frames each way and what went wrong on the link (JSON-serializable)."""
        return {
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "bad_frames_at_host": self.parser.stats.bad_frames,
            "bad_frames_at_mcu": self.mcu_bad_total,
            "mcu_frames_lost": self.mcu_frames_lost,
            "retries": self.retries,
            "watchdog_trips": self.watchdog_trips,
            "mcu_events": len(self.events),
        }


class McuView:
    """The MCU's latest report as attributes of the backend (``self._ch``: a McuChannel)."""

    _ch: McuChannel

    @property
    def mcu_state(self) -> McuState:
        return self._ch.mcu_state

    @property
    def fault_flags(self) -> int:
        return self._ch.fault_flags

    @property
    def mcu_time_us(self) -> int:
        return self._ch.mcu_time_us

    @property
    def mcu_events(self) -> Any:
        """MCU-side events, a deque of (mcu_time_us, state, fault_flags), newest last."""
        return self._ch.events

    @property
    def mcu_frames_lost(self) -> int:
        return self._ch.mcu_frames_lost

    @property
    def _q(self) -> np.ndarray:
        return self._ch.q

    @property
    def _dq(self) -> np.ndarray:
        return self._ch.dq
