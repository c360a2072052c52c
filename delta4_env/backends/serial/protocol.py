"""The delta4 host <-> MCU wire protocol: framing, CRC, the message table, encode/decode.

Specified in ``docs/protocol.md``; this module is the reference implementation. A frame is::

    A5 5A | LEN u8 | TYPE u8 | SEQ u16 | PAYLOAD (LEN bytes) | CRC32 u32

little-endian, the CRC-32 (IEEE 802.3, as :func:`zlib.crc32`) covering LEN..PAYLOAD. Every message
type has one fixed payload length, which the parser checks before waiting for the payload, so a
corrupted header costs at most one frame. :func:`schema_hash` hashes the layout table; both ends
compare it at the handshake.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import struct
import zlib
from collections.abc import Iterator
from typing import Any

PROTOCOL_VERSION = 4
SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<BBH")  # LEN, TYPE, SEQ (after the two SYNC bytes)
CRC = struct.Struct("<I")
HEADER_SIZE = len(SYNC) + HEADER.size  # 6
OVERHEAD = HEADER_SIZE + CRC.size  # 10
MAX_PAYLOAD = 128
N_JOINTS = 4
PLANT_LABEL_MAX = 64  # bytes of HELLO_ACK's plant_label (UTF-8, NUL-padded)


class MsgType(enum.IntEnum):
    """Message type ids: host -> MCU below 0x80, MCU -> host from 0x80."""

    HELLO = 0x01
    ENABLE = 0x02
    DISABLE = 0x03
    TORQUE = 0x04
    HEARTBEAT = 0x05
    ESTOP = 0x06
    ESTOP_CLEAR = 0x07
    LAW = 0x08  # select the on-board law and its gains (answered by STATE)
    REFERENCE = 0x09  # one reference sample for one tick of the run (not answered)
    RESIDUAL = 0x0A  # a torque added to the law's output, held (not answered)
    RUN = 0x0B  # start or stop the on-board law (answered by STATE)
    HELLO_ACK = 0x81
    STATE = 0x82
    REPORT = 0x83  # the run's state at one tick (unsolicited)


class McuState(enum.IntEnum):
    """The MCU state machine (docs/protocol.md, 'MCU state machine')."""

    IDLE = 0  # booted, no handshake yet: outputs at zero torque, drives disabled
    DISABLED = 1  # handshake done, drives disabled (zero torque)
    ENABLED = 2  # drives enabled, TORQUE commands applied, watchdog armed
    FAULT = 3  # a latched fault: zero torque until DISABLE acknowledges it
    ESTOP = 4  # e-stop latched: zero torque, drives disabled until ESTOP_CLEAR


class Reply(enum.IntEnum):
    """``reply`` field of STATE / HELLO_ACK: what became of the host frame echoed."""

    OK = 0
    REFUSED_STATE = 1  # not allowed in the current MCU state
    REFUSED_FAULT = 2  # a latched fault or e-stop forbids it
    BAD_VALUE = 3  # non-finite torque
    STALE_SEQ = 4  # TORQUE not newer than the last one applied: dropped
    VERSION_MISMATCH = 5
    SCHEMA_MISMATCH = 6
    PERIOD_MISMATCH = 7
    ESTOP_ACTIVE = 8  # ESTOP_CLEAR while the e-stop button is still pressed
    NOT_READY = 9  # the brake is still releasing, or a controlled stop is running: retry
    EVENT = 0xFF  # unsolicited STATE after an MCU-side event (fault, e-stop button)


class Fault(enum.IntFlag):
    """``fault_flags`` bitfield (u32)."""

    WATCHDOG = 1 << 0  # no fresh TORQUE for more than N control periods while ENABLED
    ESTOP_HOST = 1 << 1  # an ESTOP frame was received
    ESTOP_BUTTON = 1 << 2  # the hardware e-stop input is (or was) active
    BAD_COMMAND = 1 << 3  # a non-finite torque was received
    TORQUE_CLAMPED = 1 << 4  # live: the last TORQUE exceeded the firmware limit and was clamped
    JOINT_LIMIT = 1 << 5  # an encoder beyond the firmware hard limit
    OVERSPEED = 1 << 6  # |dq| beyond the firmware velocity limit
    ENCODER = 1 << 7  # an encoder read error
    DRIVE_ALARM_1 = 1 << 8  # drive ALM output asserted, joint 1 (bits 8..11: joints 1..4)
    DRIVE_ALARM_2 = 1 << 9
    DRIVE_ALARM_3 = 1 << 10
    DRIVE_ALARM_4 = 1 << 11
    PLANT = 1 << 12  # emulator only: the simulated plant raised
    LIMIT_RECOVERY = 1 << 13  # live: a joint beyond its hard limit, only inward torque output
    BUFFER_UNDERRUN = 1 << 14  # the run's reference buffer ran dry: held, ramped to zero
    UNDERRUN_HOLD = 1 << 15  # live: the buffer is dry, the law holds the last reference / ramps
    RX_ERROR = 1 << 16  # live: at least one bad frame received since the previous STATE
    REF_ERROR = 1 << 17  # live: a REFERENCE or RESIDUAL was refused since the previous report
    TRACKING = 1 << 18  # latched: a run's tracking error stayed beyond its bound
    BRAKE_SLIP = 1 << 19  # latched: the joints moved while the brake alone was to hold them
    RATE_LIMITED = 1 << 20  # live: the torque output was rate-limited (TORQUE or RESIDUAL)
    RESIDUAL_STALE = 1 << 21  # live: no RESIDUAL for the timeout: the residual decays to zero


DRIVE_ALARMS = Fault.DRIVE_ALARM_1 | Fault.DRIVE_ALARM_2 | Fault.DRIVE_ALARM_3 | Fault.DRIVE_ALARM_4
ESTOP_FAULTS = Fault.ESTOP_HOST | Fault.ESTOP_BUTTON
LATCHED_FAULTS = (
    Fault.WATCHDOG
    | Fault.BAD_COMMAND
    | Fault.JOINT_LIMIT
    | Fault.OVERSPEED
    | Fault.ENCODER
    | DRIVE_ALARMS
    | Fault.PLANT
    | Fault.BUFFER_UNDERRUN
    | Fault.TRACKING
    | Fault.BRAKE_SLIP
)


class Law(enum.IntEnum):
    """``law`` of a LAW frame: the paper's four laws (baselines/), or none (torque mode)."""

    NONE = 0
    PID = 1
    SPID = 2
    SMC = 3
    SSMC = 4


class Mode(enum.IntEnum):
    """``mode`` of STATE and REPORT: what produces the torque output (docs/protocol.md 8)."""

    OFF = 0  # servo off, zero torque
    HOLD = 1  # the MCU holds a pose under power (after ENABLE, after RUN 0, a powered hold)
    TORQUE = 2  # the host's TORQUE frames
    RUN = 3  # the on-board law (section 16)
    STOP = 4  # the controlled stop: decelerate, hold, engage the brake, release the torque


class Brake(enum.IntEnum):
    """``brake`` of STATE and REPORT: the holding brake as the MCU commands and times it."""

    NONE = 0  # the drives have no brake (announced in HELLO_ACK)
    ENGAGED = 1
    RELEASING = 2  # release commanded, its release time not yet over
    RELEASED = 3
    ENGAGING = 4  # engage commanded, its engage time not yet over


class EstopReason(enum.IntEnum):
    """``reason`` of an ESTOP frame (logged by the MCU, no other effect)."""

    OPERATOR = 0
    HOST_CLOSE = 1
    HOST_EXCEPTION = 2
    HOST_FAULT = 3


def describe_faults(flags: int) -> str:
    """'WATCHDOG|ESTOP_HOST' for a flags value, 'none' for 0."""
    names = [f.name for f in Fault if f.name and flags & f]
    unknown = flags & ~sum(int(f) for f in Fault)
    if unknown:
        names.append(f"0x{unknown:x}")
    return "|".join(names) or "none"


# ---- the message layout table ---------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    code: str  # struct code of one element: B H I i f, or s (bytes, NUL-padded)
    count: int = 1

    @property
    def fmt(self) -> str:
        return f"{self.count}{self.code}" if self.count > 1 else self.code

    @property
    def items(self) -> int:
        """Values this field packs to (a byte string is one)."""
        return 1 if self.code == "s" else self.count


@dataclasses.dataclass(frozen=True)
class MessageSpec:
    type: MsgType
    fields: tuple[Field, ...]

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(f.fmt for f in self.fields))

    @property
    def size(self) -> int:
        return self.struct.size


F = Field
LAYOUT: dict[MsgType, MessageSpec] = {
    spec.type: spec
    for spec in (
        MessageSpec(
            MsgType.HELLO,
            (F("version", "H"), F("schema_hash", "I"), F("control_period_us", "I")),
        ),
        MessageSpec(MsgType.ENABLE, (F("gravity", "f", N_JOINTS),)),
        MessageSpec(MsgType.DISABLE, ()),
        MessageSpec(MsgType.TORQUE, (F("tau", "f", N_JOINTS),)),
        MessageSpec(MsgType.HEARTBEAT, ()),
        MessageSpec(MsgType.ESTOP, (F("reason", "B"),)),
        MessageSpec(MsgType.ESTOP_CLEAR, ()),
        MessageSpec(
            MsgType.LAW,
            (
                F("law", "B"),
                F("time_unit", "f"),
                F("boundary_layer", "f"),
                F("residual_limit", "f"),
                F("gains", "f", 4 * N_JOINTS),
            ),
        ),
        MessageSpec(
            MsgType.REFERENCE,
            (
                F("index", "I"),
                F("q", "f", N_JOINTS),
                F("dq", "f", N_JOINTS),
                F("ddq", "f", N_JOINTS),
            ),
        ),
        MessageSpec(MsgType.RESIDUAL, (F("tau", "f", N_JOINTS),)),
        MessageSpec(
            MsgType.RUN,
            (
                F("run", "B"),
                F("report_every", "H"),
                F("hold_periods", "H"),
            ),
        ),
        MessageSpec(
            MsgType.HELLO_ACK,
            (
                F("echo_seq", "H"),
                F("version", "H"),
                F("schema_hash", "I"),
                F("control_period_us", "I"),
                F("watchdog_periods", "H"),
                F("n_joints", "B"),
                F("encoder_bits", "B"),
                F("mcu_state", "B"),
                F("reply", "B"),
                F("torque_limit", "f"),
                F("fault_flags", "I"),
                F("mcu_time_us", "I"),
                F("hold_timeout_periods", "H"),
                F("brake", "B"),
                F("brake_release_ms", "H"),
                F("brake_engage_ms", "H"),
                F("simulated", "B"),
                F("plant_hash", "I"),
                F("plant_label", "s", PLANT_LABEL_MAX),
            ),
        ),
        MessageSpec(
            MsgType.STATE,
            (
                F("mcu_time_us", "I"),
                F("echo_seq", "H"),
                F("mcu_state", "B"),
                F("reply", "B"),
                F("fault_flags", "I"),
                F("rx_bad_frames", "H"),
                F("counts", "i", N_JOINTS),
                F("dq", "f", N_JOINTS),
                F("tau_applied", "f", N_JOINTS),
                F("mode", "B"),
                F("brake", "B"),
            ),
        ),
        MessageSpec(
            MsgType.REPORT,
            (
                F("mcu_time_us", "I"),
                F("tick", "I"),
                F("buffered", "H"),
                F("mcu_state", "B"),
                F("fault_flags", "I"),
                F("counts", "i", N_JOINTS),
                F("dq", "f", N_JOINTS),
                F("tau_applied", "f", N_JOINTS),
                F("mode", "B"),
                F("brake", "B"),
                F("ref_rejected", "H"),
            ),
        ),
    )
}
PAYLOAD_SIZES: dict[int, int] = {int(t): spec.size for t, spec in LAYOUT.items()}
_STRUCTS: dict[int, struct.Struct] = {int(t): spec.struct for t, spec in LAYOUT.items()}
assert max(PAYLOAD_SIZES.values()) <= MAX_PAYLOAD


def schema_text() -> str:
    """The canonical text that :func:`schema_hash` hashes: the layout table, then the codes
    (states, replies, fault bits), so that a changed meaning changes the hash too."""
    lines = [f"delta4-proto/{PROTOCOL_VERSION} sync=a55a len:B type:B seq:H crc32:I le"]
    for t in sorted(LAYOUT):
        spec = LAYOUT[t]
        fields = ",".join(f"{f.name}:{f.fmt}" for f in spec.fields)
        lines.append(f"{int(t):02x} {t.name}({fields})")
    lines.append("states " + " ".join(f"{s.name}={int(s)}" for s in McuState))
    lines.append("replies " + " ".join(f"{r.name}={int(r)}" for r in Reply))
    lines.append("laws " + " ".join(f"{law.name}={int(law)}" for law in Law))
    lines.append("modes " + " ".join(f"{m.name}={int(m)}" for m in Mode))
    lines.append("brakes " + " ".join(f"{b.name}={int(b)}" for b in Brake))
    bits = " ".join(f"{f.name}={int(f).bit_length() - 1}" for f in Fault if f.name)
    lines.append("faults " + bits)
    return "\n".join(lines) + "\n"


def schema_hash() -> int:
    """First 4 bytes (little-endian u32) of the SHA-256 of :func:`schema_text`."""
    digest = hashlib.sha256(schema_text().encode("ascii")).digest()
    return int.from_bytes(digest[:4], "little")


SCHEMA_HASH = schema_hash()


# ---- messages ------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Message:
    """One decoded frame: its type, sequence number and named fields."""

    type: MsgType
    seq: int
    fields: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["fields"][name]
        except KeyError:
            raise AttributeError(name) from None


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def frame(type_: int, seq: int, payload: bytes = b"") -> bytes:
    """Wrap a payload: SYNC, header, payload, CRC."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(len(payload), type_, seq & 0xFFFF) + payload
    return SYNC + body + CRC.pack(crc32(body))


def pack_payload(type_: MsgType, **values: Any) -> bytes:
    """Payload bytes of message ``type_`` from its named fields (arrays as sequences)."""
    spec = LAYOUT[type_]
    if len(values) != len(spec.fields) or any(f.name not in values for f in spec.fields):
        missing = [f.name for f in spec.fields if f.name not in values]
        extra = sorted(set(values) - {f.name for f in spec.fields})
        raise ValueError(f"{type_.name}: missing fields {missing}, unknown fields {extra}")
    flat: list[Any] = []
    for f in spec.fields:
        v = values[f.name]
        if f.code == "s":
            flat.append(bytes(v))
        elif f.count > 1:
            if len(v) != f.count:
                raise ValueError(f"{type_.name}.{f.name} needs {f.count} values, got {len(v)}")
            flat.extend(v)
        else:
            flat.append(v)
    try:
        return _STRUCTS[type_].pack(*flat)
    except struct.error as exc:
        raise ValueError(f"{type_.name}: {exc}") from None


def encode(type_: MsgType, seq: int, **values: Any) -> bytes:
    """A complete frame of message ``type_``."""
    return frame(int(type_), seq, pack_payload(type_, **values))


def decode(type_: int, seq: int, payload: bytes) -> Message:
    """Named fields of a payload whose length was already checked by the parser."""
    t = MsgType(type_)
    spec = LAYOUT[t]
    flat = _STRUCTS[type_].unpack(payload)
    out: dict[str, Any] = {}
    i = 0
    for f in spec.fields:
        if f.items > 1:
            out[f.name] = tuple(flat[i : i + f.count])
        else:
            out[f.name] = flat[i]
        i += f.items
    return Message(t, seq, out)


# ---- the receiver --------------------------------------------------------------------
@dataclasses.dataclass
class ParserStats:
    bytes_in: int = 0
    frames: int = 0
    crc_errors: int = 0
    header_errors: int = 0
    bytes_skipped: int = 0

    @property
    def bad_frames(self) -> int:
        return self.crc_errors + self.header_errors


@dataclasses.dataclass(frozen=True)
class RawFrame:
    type: int
    seq: int
    payload: bytes
    raw: bytes
    bad_before: int = 0  # bad frames detected in the same feed before this frame


class Parser:
    """Byte stream -> frames. Never raises on input; resynchronises byte by byte.

    On any header or CRC error only the first SYNC byte is dropped and the hunt restarts right
    after it, so a valid frame that follows garbage or a damaged frame is always recovered.
    ``sizes`` maps the accepted message types to their payload lengths.
    """

    def __init__(self, sizes: dict[int, int] | None = None) -> None:
        self.sizes = dict(PAYLOAD_SIZES if sizes is None else sizes)
        self._buf = bytearray()
        self.stats = ParserStats()

    def reset(self) -> None:
        self._buf.clear()

    def feed_raw(self, data: bytes | bytearray | memoryview) -> list[RawFrame]:
        """Append bytes; return the complete valid frames now available, in order."""
        buf = self._buf
        buf += data
        self.stats.bytes_in += len(data)
        out: list[RawFrame] = []
        i = 0
        n = len(buf)
        bad_mark = self.stats.bad_frames
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                keep = n - 1 if n and buf[-1] == SYNC[0] else n
                self.stats.bytes_skipped += max(0, keep - i)
                i = max(i, keep)
                break
            self.stats.bytes_skipped += j - i
            i = j
            if n - j < HEADER_SIZE:
                break
            length, type_, seq = HEADER.unpack_from(buf, j + 2)
            if self.sizes.get(type_) != length:
                self.stats.header_errors += 1
                i = j + 1
                continue
            end = j + HEADER_SIZE + length
            if n < end + CRC.size:
                break
            (crc,) = CRC.unpack_from(buf, end)
            if crc32(memoryview(buf)[j + 2 : end]) != crc:
                self.stats.crc_errors += 1
                i = j + 1
                continue
            bad = self.stats.bad_frames
            out.append(
                RawFrame(
                    type_,
                    seq,
                    bytes(buf[j + HEADER_SIZE : end]),
                    bytes(buf[j : end + 4]),
                    bad - bad_mark,
                )
            )
            bad_mark = bad
            self.stats.frames += 1
            i = end + CRC.size
        del buf[:i]
        return out

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Like :meth:`feed_raw`, decoded into messages."""
        return [decode(f.type, f.seq, f.payload) for f in self.feed_raw(data)]


def host_parser() -> Parser:
    """A parser accepting only MCU -> host messages."""
    return Parser({t: s for t, s in PAYLOAD_SIZES.items() if t >= 0x80})


def mcu_parser() -> Parser:
    """A parser accepting only host -> MCU messages."""
    return Parser({t: s for t, s in PAYLOAD_SIZES.items() if t < 0x80})


def seq_newer(a: int, b: int) -> bool:
    """True if u16 sequence number ``a`` is newer than ``b`` (RFC 1982 serial arithmetic)."""
    d = (a - b) & 0xFFFF
    return 0 < d < 0x8000


def iter_layout() -> Iterator[tuple[MessageSpec, int]]:
    """(spec, frame size) for each message type, in type order (for docs and tests)."""
    for t in sorted(LAYOUT):
        yield LAYOUT[t], LAYOUT[t].size + OVERHEAD


if __name__ == "__main__":  # print the table and the hash, for the firmware side
    print(schema_text(), end="")
    print(f"schema_hash = 0x{SCHEMA_HASH:08X}")
