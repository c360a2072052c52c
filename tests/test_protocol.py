"""Wire protocol: round trips, the parser under garbage and bit errors, the schema hash."""

from __future__ import annotations

import importlib.util
import itertools
import math
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcu_bench import KINDS, have_firmware_tools

from delta4_env.backends.serial import protocol as proto

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

_CODES = {
    "B": st.integers(0, 2**8 - 1),
    "H": st.integers(0, 2**16 - 1),
    "I": st.integers(0, 2**32 - 1),
    "i": st.integers(-(2**31), 2**31 - 1),
    "f": st.floats(width=32, allow_nan=False),
}


def _field(f: proto.Field) -> st.SearchStrategy:
    if f.code == "s":
        return st.binary(min_size=f.count, max_size=f.count)
    one = _CODES[f.code]
    return st.tuples(*[one] * f.count) if f.count > 1 else one


@st.composite
def messages(draw: st.DrawFn) -> tuple[proto.MsgType, int, dict]:
    t = draw(st.sampled_from(sorted(proto.LAYOUT)))
    values = {f.name: draw(_field(f)) for f in proto.LAYOUT[t].fields}
    return t, draw(st.integers(0, 0xFFFF)), values


def sample_frames() -> list[bytes]:
    """One frame of every message type, with non-trivial values."""
    out = []
    for k, t in enumerate(sorted(proto.LAYOUT)):
        values = {}
        for f in proto.LAYOUT[t].fields:
            v = (0.123 * (k + 1)) if f.code == "f" else (37 * (k + 1)) % 200
            if f.code == "s":
                values[f.name] = b"real rig".ljust(f.count, b"\0")
                continue
            values[f.name] = [v] * f.count if f.count > 1 else v
        out.append(proto.encode(t, 1000 + k, **values))
    return out


# ---- framing and round trips -----------------------------------------------------------
def test_frame_layout() -> None:
    frame = proto.encode(proto.MsgType.TORQUE, 0x1234, tau=[1.0, -2.0, 0.5, 0.0])
    assert frame[:2] == b"\xa5\x5a"
    assert frame[2] == 16 and frame[3] == 0x04 and frame[4:6] == b"\x34\x12"
    assert struct.unpack("<4f", frame[6:22]) == (1.0, -2.0, 0.5, 0.0)
    assert struct.unpack("<I", frame[22:26])[0] == proto.crc32(frame[2:22])
    assert len(frame) == 26
    # CRC-32/ISO-HDLC check value
    assert proto.crc32(b"123456789") == 0xCBF43926


@settings(max_examples=300, deadline=None)
@given(messages())
def test_round_trip(msg: tuple[proto.MsgType, int, dict]) -> None:
    t, seq, values = msg
    frame = proto.encode(t, seq, **values)
    (got,) = proto.Parser().feed(frame)
    assert got.type == t and got.seq == seq
    assert got.fields == values


def test_nan_survives_encoding_bit_exact() -> None:
    # The protocol can carry NaN (the MCU must reject it); the host never sends one.
    (got,) = proto.Parser().feed(
        proto.encode(proto.MsgType.TORQUE, 1, tau=[math.nan, 0.0, 0.0, 0.0])
    )
    assert math.isnan(got.tau[0])


def test_encode_refuses_bad_messages() -> None:
    with pytest.raises(ValueError, match="missing"):
        proto.encode(proto.MsgType.HELLO, 1, version=1)
    with pytest.raises(ValueError, match="unknown"):
        proto.encode(proto.MsgType.ENABLE, 1, extra=3)
    with pytest.raises(ValueError, match="4 values"):
        proto.encode(proto.MsgType.TORQUE, 1, tau=[1.0, 2.0])
    with pytest.raises(ValueError):
        proto.encode(proto.MsgType.ESTOP, 1, reason=300)
    with pytest.raises(ValueError, match="exceeds"):
        proto.frame(0x10, 1, bytes(proto.MAX_PAYLOAD + 1))


def test_seq_newer_wraps() -> None:
    assert proto.seq_newer(1, 0) and proto.seq_newer(0, 0xFFFF) and proto.seq_newer(5, 0xFFF0)
    assert (
        not proto.seq_newer(0, 0) and not proto.seq_newer(0, 1) and not proto.seq_newer(0xFFF0, 5)
    )


def test_describe_faults() -> None:
    assert proto.describe_faults(0) == "none"
    assert (
        proto.describe_faults(proto.Fault.WATCHDOG | proto.Fault.DRIVE_ALARM_3)
        == "WATCHDOG|DRIVE_ALARM_3"
    )
    assert "0x80000000" in proto.describe_faults(1 << 31)


# ---- schema hash -------------------------------------------------------------------------
def test_schema_hash_covers_layout() -> None:
    text = proto.schema_text()
    assert proto.schema_hash() == proto.SCHEMA_HASH
    for spec in proto.LAYOUT.values():
        assert spec.type.name in text
        for f in spec.fields:
            assert f"{f.name}:{f.fmt}" in text


def test_schema_hash_changes_with_any_layout_or_code(monkeypatch: pytest.MonkeyPatch) -> None:
    """The hash is not a constant: a field, a type or the version changes it."""
    before = proto.schema_hash()
    torque = proto.LAYOUT[proto.MsgType.TORQUE]
    wider = proto.MessageSpec(proto.MsgType.TORQUE, (proto.Field("tau", "f", 5),))
    monkeypatch.setitem(proto.LAYOUT, proto.MsgType.TORQUE, wider)
    assert proto.schema_hash() != before
    monkeypatch.setitem(proto.LAYOUT, proto.MsgType.TORQUE, torque)
    assert proto.schema_hash() == before
    monkeypatch.setattr(proto, "PROTOCOL_VERSION", proto.PROTOCOL_VERSION + 1)
    assert proto.schema_hash() != before


def test_spec_document_matches_code() -> None:
    doc = DOC.read_text()
    assert f"0x{proto.SCHEMA_HASH:08X}" in doc, "docs/protocol.md states a stale schema hash"
    assert f"PROTOCOL_VERSION = {proto.PROTOCOL_VERSION}" in doc
    assert proto.schema_text().strip() in doc, "docs/protocol.md: canonical schema text out of date"
    for spec, size in proto.iter_layout():
        row = re.search(rf"\|\s*`0x{int(spec.type):02X}`\s*\|\s*{spec.type.name}\s*\|.*", doc)
        assert row, f"message {spec.type.name} missing from the table"
        assert f"| {spec.size} | {size} |" in row.group(0), f"{spec.type.name}: sizes in doc"


def test_spec_document_test_vectors() -> None:
    doc = " ".join(DOC.read_text().split())
    frames = [
        proto.encode(
            proto.MsgType.HELLO,
            1,
            version=proto.PROTOCOL_VERSION,
            schema_hash=proto.SCHEMA_HASH,
            control_period_us=1000,
        ),
        proto.encode(proto.MsgType.ENABLE, 2, gravity=[-0.69, -0.69, -0.5, 0.0]),
        proto.encode(proto.MsgType.TORQUE, 3, tau=[1.0, -0.5, 0.0, 2.0]),
        proto.encode(proto.MsgType.ESTOP, 4, reason=0),
        proto.encode(
            proto.MsgType.STATE,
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
            mode=2,
            brake=3,
        ),
    ]
    for frame in frames:
        assert " ".join(f"{b:02x}" for b in frame) in doc


# ---- the parser --------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_parser_never_raises_on_garbage(data: bytes) -> None:
    parser = proto.Parser()
    for i in range(0, len(data), 7):
        parser.feed(data[i : i + 7])
    assert parser.stats.bytes_in == len(data)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(messages(), st.binary(max_size=40)), min_size=1, max_size=12),
    st.lists(st.integers(1, 64), min_size=1, max_size=20),
)
def test_valid_frames_recovered_through_garbage(
    items: list[tuple[tuple[proto.MsgType, int, dict], bytes]], chunks: list[int]
) -> None:
    """Garbage before each valid frame never costs that frame, for any chunking."""
    stream = b""
    expected = []
    for (t, seq, values), garbage in items:
        frame = proto.encode(t, seq, **values)
        stream += garbage + frame
        expected.append(frame)
    parser = proto.Parser()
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
    real = proto.encode(proto.MsgType.STATE, 7, **_state_values())
    fake_header = proto.SYNC + bytes(
        [proto.PAYLOAD_SIZES[0x82], 0x82, 0, 0]
    )  # claims a 62-byte payload
    for garbage in (fake_header, fake_header + b"\x00" * 10, proto.SYNC, proto.SYNC[:1], real[:30]):
        got = proto.Parser().feed_raw(garbage + real)
        assert [f.raw for f in got] == [real], garbage


def _state_values() -> dict:
    return {
        f.name: ([1] * f.count if f.count > 1 else 1)
        for f in proto.LAYOUT[proto.MsgType.STATE].fields
    }


def test_wrong_length_rejected_without_waiting() -> None:
    """A header whose LEN does not fit its TYPE is dropped at once (no wait for a payload)."""
    parser = proto.Parser()
    bad = proto.SYNC + bytes([60, int(proto.MsgType.TORQUE), 0, 0])
    assert parser.feed_raw(bad) == []
    assert parser.stats.header_errors == 1
    enable = proto.encode(proto.MsgType.ENABLE, 3, gravity=[0.0] * 4)
    assert [f.raw for f in parser.feed_raw(enable)] == [enable]


def test_direction_parsers() -> None:
    hello = proto.encode(proto.MsgType.HELLO, 1, version=1, schema_hash=2, control_period_us=1000)
    assert proto.host_parser().feed(hello) == []
    assert len(proto.mcu_parser().feed(hello)) == 1


def test_every_single_bit_flip_detected() -> None:
    sentinel = proto.encode(proto.MsgType.HEARTBEAT, 42)
    flips = 0
    for frame in sample_frames():
        for bit in range(8 * len(frame)):
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            got = proto.Parser().feed_raw(bytes(bad) + sentinel)
            assert [f.raw for f in got] == [sentinel], (frame.hex(), bit)
            flips += 1
    assert flips == 8 * sum(len(f) for f in sample_frames())


def test_every_double_bit_flip_detected_in_torque_frame() -> None:
    frame = proto.encode(proto.MsgType.TORQUE, 9, tau=[0.25, -1.5, 3.0, -0.125])
    n = 8 * len(frame)
    for a, b in itertools.combinations(range(n), 2):
        bad = bytearray(frame)
        bad[a // 8] ^= 1 << (a % 8)
        bad[b // 8] ^= 1 << (b % 8)
        assert proto.Parser().feed_raw(bytes(bad)) == [], (a, b)


def test_parser_buffer_stays_bounded() -> None:
    parser = proto.Parser()
    parser.feed(bytes(range(256)) * 400)
    assert len(parser._buf) <= proto.OVERHEAD + proto.MAX_PAYLOAD


def _fuzz_module():
    path = Path(__file__).resolve().parents[1] / "scripts" / "fuzz_protocol.py"
    spec = importlib.util.spec_from_file_location("fuzz_protocol", path)
    fuzz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fuzz)
    return fuzz


@pytest.mark.parametrize("kind", KINDS)
def test_fuzz_each_mcu_one_megabyte(kind: str) -> None:
    """scripts/fuzz_protocol.py --mcu KIND --bytes 1000000: the MCU's own receiver answers
    exactly the frames the reference parser accepted, counts the same bad frames, no crash."""
    if kind != "python" and have_firmware_tools():
        pytest.skip(have_firmware_tools())
    res = _fuzz_module().run_mcu(kind, 1_000_000, seed=11)
    print({k: v for k, v in res.items() if k != "seed"})
    assert res["bytes"] >= 1_000_000 and res["crashes"] == 0 and res["accepted_corrupt"] == 0
    assert res["replies_not_matching_reference"] == 0
    assert res["mcu_frames_rx"] == res["reference_accepted"] > res["mcu_replies"] > 10_000
    assert res["mcu_bad_frames"] == res["reference_bad_frames"] > 10_000
    assert res["valid_recovered"] >= res["valid_frames"] - 10 > 14_000  # v4's larger frames


def test_fuzz_script_smoke() -> None:
    """scripts/fuzz_protocol.py on 200 kB (the full run is >= 1e6 bytes, see the script)."""
    res = _fuzz_module().run(200_000, seed=7)
    assert res["crashes"] == 0 and res["accepted_corrupt"] == 0
    assert res["valid_lost_unexplained"] == 0
    assert res["recovered"] >= res["valid_frames"] - 2 and res["valid_frames"] > 2000
