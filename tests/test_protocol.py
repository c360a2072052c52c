"""Wire protocol: round trips, the parser under garbage and bit errors, the schema hash."""

from __future__ import annotations

import itertools
import math
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from delta4_env.hardware import protocol as P

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

_CODES = {
    "B": st.integers(0, 2**8 - 1),
    "H": st.integers(0, 2**16 - 1),
    "I": st.integers(0, 2**32 - 1),
    "i": st.integers(-(2**31), 2**31 - 1),
    "f": st.floats(width=32, allow_nan=False),
}


def _field(f: P.Field) -> st.SearchStrategy:
    one = _CODES[f.code]
    return st.tuples(*[one] * f.count) if f.count > 1 else one


@st.composite
def messages(draw: st.DrawFn) -> tuple[P.MsgType, int, dict]:
    t = draw(st.sampled_from(sorted(P.LAYOUT)))
    values = {f.name: draw(_field(f)) for f in P.LAYOUT[t].fields}
    return t, draw(st.integers(0, 0xFFFF)), values


def sample_frames() -> list[bytes]:
    """One frame of every message type, with non-trivial values."""
    out = []
    for k, t in enumerate(sorted(P.LAYOUT)):
        values = {}
        for f in P.LAYOUT[t].fields:
            v = (0.123 * (k + 1)) if f.code == "f" else (37 * (k + 1)) % 200
            values[f.name] = [v] * f.count if f.count > 1 else v
        out.append(P.encode(t, 1000 + k, **values))
    return out


# ---- framing and round trips -----------------------------------------------------------
def test_frame_layout() -> None:
    frame = P.encode(P.MsgType.TORQUE, 0x1234, tau=[1.0, -2.0, 0.5, 0.0])
    assert frame[:2] == b"\xa5\x5a"
    assert frame[2] == 16 and frame[3] == 0x04 and frame[4:6] == b"\x34\x12"
    assert struct.unpack("<4f", frame[6:22]) == (1.0, -2.0, 0.5, 0.0)
    assert struct.unpack("<I", frame[22:26])[0] == P.crc32(frame[2:22])
    assert len(frame) == 26
    # CRC-32/ISO-HDLC check value
    assert P.crc32(b"123456789") == 0xCBF43926


@settings(max_examples=300, deadline=None)
@given(messages())
def test_round_trip(msg: tuple[P.MsgType, int, dict]) -> None:
    t, seq, values = msg
    frame = P.encode(t, seq, **values)
    (got,) = P.Parser().feed(frame)
    assert got.type == t and got.seq == seq
    assert got.fields == values


def test_nan_survives_encoding_bit_exact() -> None:
    # The protocol can carry NaN (the MCU must reject it); the host never sends one.
    (got,) = P.Parser().feed(P.encode(P.MsgType.TORQUE, 1, tau=[math.nan, 0.0, 0.0, 0.0]))
    assert math.isnan(got.tau[0])


def test_encode_refuses_bad_messages() -> None:
    with pytest.raises(ValueError, match="missing"):
        P.encode(P.MsgType.HELLO, 1, version=1)
    with pytest.raises(ValueError, match="unknown"):
        P.encode(P.MsgType.ENABLE, 1, extra=3)
    with pytest.raises(ValueError, match="4 values"):
        P.encode(P.MsgType.TORQUE, 1, tau=[1.0, 2.0])
    with pytest.raises(ValueError):
        P.encode(P.MsgType.ESTOP, 1, reason=300)
    with pytest.raises(ValueError, match="exceeds"):
        P.frame(0x10, 1, bytes(P.MAX_PAYLOAD + 1))


def test_seq_newer_wraps() -> None:
    assert P.seq_newer(1, 0) and P.seq_newer(0, 0xFFFF) and P.seq_newer(5, 0xFFF0)
    assert not P.seq_newer(0, 0) and not P.seq_newer(0, 1) and not P.seq_newer(0xFFF0, 5)


def test_describe_faults() -> None:
    assert P.describe_faults(0) == "none"
    assert P.describe_faults(P.Fault.WATCHDOG | P.Fault.DRIVE_ALARM_3) == "WATCHDOG|DRIVE_ALARM_3"
    assert "0x80000000" in P.describe_faults(1 << 31)


# ---- schema hash -------------------------------------------------------------------------
def test_schema_hash_covers_layout() -> None:
    text = P.schema_text()
    assert P.SCHEMA_HASH == P.schema_hash()
    for spec in P.LAYOUT.values():
        assert spec.type.name in text
        for f in spec.fields:
            assert f"{f.name}:{f.fmt}" in text


def test_spec_document_matches_code() -> None:
    doc = DOC.read_text()
    assert f"0x{P.SCHEMA_HASH:08X}" in doc, "docs/protocol.md states a stale schema hash"
    assert f"PROTOCOL_VERSION = {P.PROTOCOL_VERSION}" in doc
    assert P.schema_text().strip() in doc, "docs/protocol.md: canonical schema text out of date"
    for spec, size in P.iter_layout():
        row = re.search(rf"\|\s*`0x{int(spec.type):02X}`\s*\|\s*{spec.type.name}\s*\|.*", doc)
        assert row, f"message {spec.type.name} missing from the table"
        assert f"| {spec.size} | {size} |" in row.group(0), f"{spec.type.name}: sizes in doc"


def test_spec_document_test_vectors() -> None:
    doc = " ".join(DOC.read_text().split())
    frames = [
        P.encode(P.MsgType.HELLO, 1, version=1, schema_hash=P.SCHEMA_HASH, control_period_us=1000),
        P.encode(P.MsgType.ENABLE, 2),
        P.encode(P.MsgType.TORQUE, 3, tau=[1.0, -0.5, 0.0, 2.0]),
        P.encode(P.MsgType.ESTOP, 4, reason=0),
        P.encode(
            P.MsgType.STATE,
            17,
            mcu_time_us=123456,
            echo_seq=3,
            mcu_state=2,
            reply=0,
            fault_flags=0,
            rx_bad_frames=0,
            counts=[8440, 8440, -100, 0],
            dq=[0.0, 0.5, -0.5, 0.0],
            tau_applied=[1.0, -0.5, 0.0, 2.0],
        ),
    ]
    for frame in frames:
        assert " ".join(f"{b:02x}" for b in frame) in doc


# ---- the parser --------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_parser_never_raises_on_garbage(data: bytes) -> None:
    parser = P.Parser()
    for i in range(0, len(data), 7):
        parser.feed(data[i : i + 7])
    assert parser.stats.bytes_in == len(data)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(messages(), st.binary(max_size=40)), min_size=1, max_size=12),
    st.lists(st.integers(1, 64), min_size=1, max_size=20),
)
def test_valid_frames_recovered_through_garbage(
    items: list[tuple[tuple[P.MsgType, int, dict], bytes]], chunks: list[int]
) -> None:
    """Garbage before each valid frame never costs that frame, for any chunking."""
    stream = b""
    expected = []
    for (t, seq, values), garbage in items:
        frame = P.encode(t, seq, **values)
        stream += garbage + frame
        expected.append(frame)
    parser = P.Parser()
    got = []
    pos = 0
    for size in itertools.cycle(chunks):
        if pos >= len(stream):
            break
        got += parser.feed_raw(stream[pos : pos + size])
        pos += size
    assert [f.raw for f in got] == expected


def test_garbage_with_fake_headers() -> None:
    """SYNC + a plausible header in the garbage must not swallow the next real frame."""
    real = P.encode(P.MsgType.STATE, 7, **_state_values())
    fake_header = P.SYNC + bytes([P.PAYLOAD_SIZES[0x82], 0x82, 0, 0])  # claims a 62-byte payload
    for garbage in (fake_header, fake_header + b"\x00" * 10, P.SYNC, P.SYNC[:1], real[:30]):
        got = P.Parser().feed_raw(garbage + real)
        assert [f.raw for f in got] == [real], garbage


def _state_values() -> dict:
    return {
        f.name: ([1] * f.count if f.count > 1 else 1) for f in P.LAYOUT[P.MsgType.STATE].fields
    }


def test_wrong_length_rejected_without_waiting() -> None:
    """A header whose LEN does not fit its TYPE is dropped at once (no wait for a payload)."""
    parser = P.Parser()
    bad = P.SYNC + bytes([60, int(P.MsgType.TORQUE), 0, 0])
    assert parser.feed_raw(bad) == []
    assert parser.stats.header_errors == 1
    enable = P.encode(P.MsgType.ENABLE, 3)
    assert [f.raw for f in parser.feed_raw(enable)] == [enable]


def test_direction_parsers() -> None:
    hello = P.encode(P.MsgType.HELLO, 1, version=1, schema_hash=2, control_period_us=1000)
    assert P.host_parser().feed(hello) == []
    assert len(P.mcu_parser().feed(hello)) == 1


def test_every_single_bit_flip_detected() -> None:
    sentinel = P.encode(P.MsgType.HEARTBEAT, 42)
    flips = 0
    for frame in sample_frames():
        for bit in range(8 * len(frame)):
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            got = P.Parser().feed_raw(bytes(bad) + sentinel)
            assert [f.raw for f in got] == [sentinel], (frame.hex(), bit)
            flips += 1
    assert flips == 8 * sum(len(f) for f in sample_frames())


def test_every_double_bit_flip_detected_in_torque_frame() -> None:
    frame = P.encode(P.MsgType.TORQUE, 9, tau=[0.25, -1.5, 3.0, -0.125])
    n = 8 * len(frame)
    for a, b in itertools.combinations(range(n), 2):
        bad = bytearray(frame)
        bad[a // 8] ^= 1 << (a % 8)
        bad[b // 8] ^= 1 << (b % 8)
        assert P.Parser().feed_raw(bytes(bad)) == [], (a, b)


def test_parser_buffer_stays_bounded() -> None:
    parser = P.Parser()
    parser.feed(bytes(range(256)) * 400)
    assert len(parser._buf) <= P.OVERHEAD + P.MAX_PAYLOAD
