"""The three MCUs (and the C core under ASan + UBSan) fed one rough 10,000-frame stream: their
outputs byte for byte identical (delta4_env/app/emulation/replay.py)."""

from __future__ import annotations

import pytest
from mcu_bench import have_firmware_tools

from delta4_env import description
from delta4_env.app.emulation import replay
from delta4_env.app.emulation.firmware_build import asan_runtime
from delta4_env.app.emulation.mcu import Mcu, McuConfig
from delta4_env.app.emulation.mcu_select import MCU_KINDS, make_mcu
from delta4_env.backends.serial import protocol as proto

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)

CFG = McuConfig.from_description(description.load(), timer_counts_per_rev=16000)


@pytest.fixture(scope="module")
def stream() -> tuple[list[replay.Event], bytes]:
    events, stats = replay.session(CFG, 10_000, seed=1)
    assert stats.frames >= 10_000 and stats.stalls > 10 and stats.estops > 10
    assert stats.damaged > 100 and stats.garbage_bytes > 1000
    return events, replay.run(Mcu(CFG), events)


def test_the_stream_exercises_the_state_machine(stream) -> None:
    _events, ref = stream
    msgs = proto.host_parser().feed(b"".join(replay._sent(ref)))
    replies = {proto.Reply(m.reply) for m in msgs if m.type != proto.MsgType.REPORT}
    states = {proto.McuState(m.mcu_state) for m in msgs}
    assert set(proto.McuState) <= states
    assert {
        proto.Reply.OK,
        proto.Reply.STALE_SEQ,
        proto.Reply.BAD_VALUE,
        proto.Reply.EVENT,
        proto.Reply.REFUSED_FAULT,
        proto.Reply.ESTOP_ACTIVE,
        proto.Reply.NOT_READY,
    } <= replies
    assert sum(m.type == proto.MsgType.REPORT for m in msgs) > 50  # on-board laws ran
    assert {int(m) for m in proto.Mode} <= {
        m.mode for m in msgs if m.type != proto.MsgType.HELLO_ACK
    }
    assert {int(b) for b in proto.Brake if b != proto.Brake.NONE} <= {
        m.brake for m in msgs if m.type != proto.MsgType.HELLO_ACK
    }
    flags = 0
    for m in msgs:
        flags |= m.fault_flags
    for f in (
        proto.Fault.WATCHDOG,
        proto.Fault.JOINT_LIMIT,
        proto.Fault.RX_ERROR,
        proto.Fault.TORQUE_CLAMPED,
        proto.Fault.DRIVE_ALARM_1,
        proto.Fault.ESTOP_BUTTON,
        proto.Fault.RATE_LIMITED,
        proto.Fault.BUFFER_UNDERRUN,
        proto.Fault.BRAKE_SLIP,  # the scripted rig moves on while the brake holds
    ):
        assert flags & f, f.name


@pytest.mark.parametrize("kind", [k for k in MCU_KINDS if k != "python"])
def test_same_stream_byte_identical(stream, kind: str) -> None:
    events, ref = stream
    mcu = make_mcu(kind, CFG)
    try:
        out = replay.run(mcu, events)
    finally:
        mcu.close()
    diff = replay.differing_bytes(ref, out)
    print(f"{kind}: {len(out)} output bytes, {diff} differing from python")
    assert diff == 0


def test_a_different_firmware_is_detected(stream) -> None:
    """The comparison can fail: one more watchdog period changes the output."""
    events, ref = stream
    other = McuConfig.from_description(
        description.load(), timer_counts_per_rev=16000, watchdog_periods=6
    )
    assert replay.differing_bytes(ref, replay.run(Mcu(other), events)) > 0


def test_c_core_clean_under_asan_and_ubsan(stream) -> None:
    events, ref = stream
    if asan_runtime() is None:
        pytest.skip("no AddressSanitizer runtime (libasan) on this machine: UBSan only")
    out, report = replay.run_sanitized(CFG, events)
    assert "runtime error" not in report and "AddressSanitizer" not in report, report
    assert replay.differing_bytes(ref, out) == 0
