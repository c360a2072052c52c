"""docs/protocol.md sections 7-10 for the three MCUs (python reference, C core, Thumb build).

Every test runs against each MCU; each spec point of issue 13 has a test here that pins it
(named in the docstring).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcu_bench import DESC, DT, KINDS, Bench, M, R, S, have_firmware_tools, limit_q

from delta4_env.backends.serial import protocol as proto

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)


@pytest.fixture(params=KINDS)
def bench(request: pytest.FixtureRequest):
    b = Bench(request.param)
    yield b
    b.close()


def make(bench: Bench, **changes: object) -> Bench:
    return Bench(bench.mcu.kind, **changes)


# ---- handshake ---------------------------------------------------------------------------
def test_handshake_and_refusals_before_it(bench: Bench) -> None:
    b = bench
    assert b.mcu.status().state == S.IDLE
    assert b.enable().reply == R.REFUSED_STATE
    assert b.torque(1.0).reply == R.REFUSED_STATE
    assert b.mcu.torque == (0.0,) * 4 and not b.mcu.servo_on
    ack = b.hello()
    assert ack.type == M.HELLO_ACK and ack.echo_seq == b.seq
    assert (ack.reply, ack.mcu_state, ack.watchdog_periods, ack.encoder_bits) == (0, 1, 5, 17)
    assert ack.schema_hash == proto.SCHEMA_HASH and ack.control_period_us == 1000
    assert ack.version == proto.PROTOCOL_VERSION
    assert b.torque(1.0).reply == R.REFUSED_STATE


def test_first_seq_is_one_and_counts_every_frame(bench: Bench) -> None:
    """Silent point 'the MCU's first SEQ': 1, then +1 per frame sent (replies and EVENTs)."""
    b = bench
    seqs = [m.seq for m in b.raw(proto.encode(M.HEARTBEAT, 7) + proto.encode(M.HEARTBEAT, 8))]
    assert seqs == [1, 2]
    assert b.hello().seq == 3


def test_torque_limit_is_the_full_scale_torque(bench: Bench) -> None:
    """Silent point 'the value of torque_limit': command_full_scale_torque (units story)."""
    ack = bench.hello()
    assert ack.torque_limit == pytest.approx(DESC.command_full_scale_torque, rel=1e-6)


@pytest.mark.parametrize(
    ("field", "value", "code"),
    [
        ("version", 99, R.VERSION_MISMATCH),
        ("schema_hash", proto.SCHEMA_HASH ^ 1, R.SCHEMA_MISMATCH),
        ("control_period_us", 2000, R.PERIOD_MISMATCH),
    ],
)
def test_handshake_mismatch(bench: Bench, field: str, value: int, code: proto.Reply) -> None:
    b = bench
    ack = b.hello(**{field: value})
    assert ack.reply == code and ack.mcu_state == S.IDLE
    assert b.enable().reply == R.REFUSED_STATE


def test_hello_mismatch_order(bench: Bench) -> None:
    """Silent point 'several HELLO mismatches': version, then schema hash, then period."""
    b = bench
    assert b.hello(version=9, schema_hash=1, control_period_us=7).reply == R.VERSION_MISMATCH
    assert b.hello(schema_hash=1, control_period_us=7).reply == R.SCHEMA_MISMATCH
    assert b.hello(control_period_us=7).reply == R.PERIOD_MISMATCH


def test_hello_ack_carries_live_flags(bench: Bench) -> None:
    """Spec point (f): HELLO_ACK's fault_flags are STATE's, latched and live (RX_ERROR)."""
    b = bench
    b.raw(proto.SYNC + bytes([3, int(M.TORQUE), 0, 0]))  # a bad header
    ack = b.hello()
    assert ack.fault_flags & proto.Fault.RX_ERROR
    assert not b.one(M.HEARTBEAT).fault_flags & proto.Fault.RX_ERROR  # reported once


def test_hello_in_fault_or_estop_answered_ok(bench: Bench) -> None:
    """Silent point 'reply to HELLO in FAULT or ESTOP': OK with the state unchanged, so a new
    host can connect and then clear the latch explicitly (--clear-estop)."""
    b = bench.enabled()
    b.one(M.ESTOP, reason=0)
    ack = b.hello()
    assert ack.reply == R.OK and ack.mcu_state == S.ESTOP
    assert ack.fault_flags & proto.Fault.ESTOP_HOST
    assert b.one(M.ESTOP_CLEAR).mcu_state == S.DISABLED
    b.stopped()  # the controlled stop the ESTOP began runs to its end
    b.enable()
    b.release_brake()
    b.torque(math.nan)
    ack = b.hello()
    assert ack.reply == R.OK and ack.mcu_state == S.FAULT
    assert b.one(M.DISABLE).mcu_state == S.DISABLED


# ---- TORQUE --------------------------------------------------------------------------------
def test_torque_applied_clamped_and_echoed(bench: Bench) -> None:
    """Clamped at the full scale, and rate-limited on the way (0.5 N*m per TORQUE: v4)."""
    b = bench.enabled()
    for _ in range(2):
        assert b.torque([1.0, -1.2, 10.0, -10.0]).fault_flags & proto.Fault.RATE_LIMITED
    st = b.torque([1.0, -1.2, 10.0, -10.0])
    assert st.echo_seq == b.seq and st.reply == R.OK
    lim = DESC.command_full_scale_torque
    assert b.mcu.torque == pytest.approx((1.0, -1.2, lim, -lim), rel=1e-6)
    assert st.fault_flags & proto.Fault.TORQUE_CLAMPED
    assert st.tau_applied == pytest.approx([1.0, -1.2, lim, -lim], rel=1e-6)
    assert st.counts == (round(0.4 / DESC.encoder_resolution),) * 4


def test_torque_clamped_lasts_while_the_clamped_torque_is_output(bench: Bench) -> None:
    """Silent point 'how long TORQUE_CLAMPED stays set': in every STATE while the torque output
    is the clamped one; cleared by an unclamped TORQUE or by the output going to zero."""
    b = bench.enabled()
    b.torque(5.0)
    assert b.one(M.HEARTBEAT).fault_flags & proto.Fault.TORQUE_CLAMPED
    assert not b.torque(0.5).fault_flags & proto.Fault.TORQUE_CLAMPED
    b.torque(5.0)
    assert not b.one(M.DISABLE).fault_flags & proto.Fault.TORQUE_CLAMPED


def test_nan_torque_one_reply_no_event(bench: Bench) -> None:
    """Spec point (b): a NaN TORQUE is answered BAD_VALUE, state FAULT, BAD_COMMAND latched;
    the reply reports the fault, so no EVENT is sent for it."""
    b = bench.enabled()
    b.torque(1.0)
    replies = b.send(M.TORQUE, tau=[math.nan, 0.0, 0.0, 0.0])
    assert len(replies) == 1
    (st,) = replies
    assert st.reply == R.BAD_VALUE and st.mcu_state == S.FAULT
    assert st.fault_flags & proto.Fault.BAD_COMMAND and st.mode == proto.Mode.STOP
    assert b.tick() == []  # and no EVENT at the next tick either
    assert b.enable().reply == R.REFUSED_FAULT
    assert b.one(M.DISABLE).mcu_state == S.DISABLED
    assert b.enable().reply == R.NOT_READY  # the controlled stop runs to its end first
    b.stopped()
    assert b.enable().mcu_state == S.ENABLED


def test_stale_checked_before_values(bench: Bench) -> None:
    """Silent point 'order of checks': state, then SEQ, then values: a stale NaN is dropped
    (STALE_SEQ) without faulting."""
    b = bench.enabled()
    b.torque(0.25)
    st = b.one(M.TORQUE, seq=b.seq - 1, tau=[math.nan] * 4)
    assert st.reply == R.STALE_SEQ and st.mcu_state == S.ENABLED
    assert b.mcu.torque == (0.25,) * 4


def test_stale_sequence_dropped(bench: Bench) -> None:
    b = bench.enabled()
    b.torque(0.25)
    st = b.torque(0.375, seq=b.seq - 2)  # a delayed duplicate
    assert st.reply == R.STALE_SEQ and b.mcu.torque == (0.25,) * 4
    assert b.torque(0.125, seq=b.seq).reply == R.STALE_SEQ  # the same SEQ again


def test_seq_floor_survives_disable_enable(bench: Bench) -> None:
    """Spec point (a): the SEQ floor moves on a HELLO answered OK, on the ENABLE that enters
    ENABLED and on each applied TORQUE; after DISABLE and ENABLE a TORQUE 1000 behind, or one
    sent before the ENABLE, is STALE_SEQ."""
    b = bench.enabled()
    b.torque(0.5, seq=5000)
    b.one(M.DISABLE, seq=5001)
    b.stopped()
    b.one(M.ENABLE, seq=5003, gravity=[0.0] * 4)
    b.release_brake()
    assert b.torque(0.2, seq=4000).reply == R.STALE_SEQ  # 1000 behind
    assert b.torque(0.2, seq=5002).reply == R.STALE_SEQ  # sent before the ENABLE
    assert b.torque(0.2, seq=5004).reply == R.OK
    b.seq = 5004
    assert b.hello(version=9).reply == R.VERSION_MISMATCH  # a refused HELLO moves nothing
    assert b.hello().reply == R.OK  # a new session: floor = this HELLO's SEQ
    b.stopped()
    b.enable()
    b.release_brake()
    assert b.torque(0.2, seq=b.seq + 1).reply == R.OK


def test_seq_floor_after_a_long_idle_wrap(bench: Bench) -> None:
    """The floor moves on ENABLE, so a host that sent 40000 frames while disabled (more than
    half the u16 space) is not refused on its next session's TORQUEs."""
    b = bench.enabled()
    b.torque(0.1)
    b.one(M.DISABLE)
    b.stopped()
    b.seq += 40_000
    b.enable()
    b.release_brake()
    assert b.torque(0.1).reply == R.OK


# ---- watchdog ------------------------------------------------------------------------------
def test_watchdog_trips_between_n_and_n_plus_one_periods(bench: Bench) -> None:
    b = bench.enabled()
    assert b.advance(0.1) == []  # the hold: its own watchdog, 250 ms of silence
    assert b.mcu.status().state == S.ENABLED
    b.now_us += 400  # command mid-period
    b.torque(0.375)
    t_cmd = b.now_us
    assert b.advance(0.0045) == [] and b.mcu.torque == (0.375,) * 4
    b.one(M.HEARTBEAT)  # heartbeats never feed the torque watchdog
    (ev,) = b.advance(0.002)
    assert ev.reply == R.EVENT and ev.mcu_state == S.FAULT
    assert ev.fault_flags & proto.Fault.WATCHDOG and ev.mode == proto.Mode.STOP
    lat = b.mcu.status().watchdog_latency_us
    assert 5000 < lat <= 6000
    assert lat == math.ceil((t_cmd + 5000 + 1) / 1000) * 1000 - t_cmd
    assert ev.mcu_time_us - t_cmd == lat


# ---- e-stop --------------------------------------------------------------------------------
def test_estop_latched_until_explicit_clear(bench: Bench) -> None:
    b = bench.enabled()
    b.torque(0.4)
    st = b.one(M.ESTOP, reason=int(proto.EstopReason.OPERATOR))
    assert st.mcu_state == S.ESTOP and st.mode == proto.Mode.STOP  # the controlled stop
    assert st.fault_flags & proto.Fault.ESTOP_HOST
    assert b.enable().reply == R.REFUSED_FAULT
    assert b.one(M.DISABLE).reply == R.REFUSED_FAULT
    assert b.torque(0.4).reply == R.REFUSED_FAULT
    assert b.hello().mcu_state == S.ESTOP  # reconnecting does not clear it
    b.advance(0.05)
    assert b.mcu.status().state == S.ESTOP
    st = b.one(M.ESTOP_CLEAR)
    assert st.mcu_state == S.DISABLED and not st.fault_flags & proto.ESTOP_FAULTS
    b.stopped()
    assert b.enable().mcu_state == S.ENABLED


def test_estop_reason_any_value(bench: Bench) -> None:
    """Silent point 'an undefined ESTOP reason': any byte latches the e-stop the same; the
    value is kept as received (log only)."""
    b = bench.enabled()
    st = b.one(M.ESTOP, reason=200)
    assert st.mcu_state == S.ESTOP and b.mcu.status().estop_reason == 200


def test_estop_button(bench: Bench) -> None:
    b = bench.enabled()
    b.inputs = 1
    (ev,) = b.tick()
    assert ev.reply == R.EVENT and ev.mcu_state == S.ESTOP
    assert ev.fault_flags & proto.Fault.ESTOP_BUTTON
    assert b.tick() == []  # latched once, one EVENT
    assert b.one(M.ESTOP_CLEAR).reply == R.ESTOP_ACTIVE
    b.inputs = 0
    b.tick()
    assert b.one(M.ESTOP_CLEAR).mcu_state == S.DISABLED


def test_estop_button_in_estop_sends_an_event(bench: Bench) -> None:
    """Silent point 'an EVENT when the button is pressed while already in ESTOP': yes, the
    latched flags changed (ESTOP_BUTTON added)."""
    b = bench.enabled()
    b.one(M.ESTOP, reason=0)
    b.inputs = 1
    (ev,) = b.tick()
    assert ev.reply == R.EVENT and ev.mcu_state == S.ESTOP
    assert ev.fault_flags & proto.Fault.ESTOP_BUTTON and ev.fault_flags & proto.Fault.ESTOP_HOST


def test_safety_hole_closed(bench: Bench) -> None:
    """Safety hole: from IDLE (no HELLO, or after a refused one) ESTOP then ESTOP_CLEAR leads
    back to IDLE, never DISABLED: ENABLE and TORQUE stay refused without a valid HELLO."""
    b = bench
    assert b.one(M.ESTOP, reason=0).mcu_state == S.ESTOP
    assert b.one(M.ESTOP_CLEAR).mcu_state == S.IDLE
    assert b.enable().reply == R.REFUSED_STATE
    assert b.torque(0.4).reply == R.REFUSED_STATE and b.mcu.torque == (0.0,) * 4
    assert b.hello().reply == R.OK
    assert b.hello(schema_hash=3).reply == R.SCHEMA_MISMATCH  # the session ends
    b.one(M.ESTOP, reason=0)
    assert b.one(M.ESTOP_CLEAR).mcu_state == S.IDLE
    b.inputs = proto.Fault.DRIVE_ALARM_1 >> 7  # ALM_1 from IDLE: FAULT ...
    b.tick()
    b.inputs = 0
    b.tick()
    assert b.one(M.DISABLE).mcu_state == S.IDLE  # ... acknowledged back to IDLE
    assert b.enable().reply == R.REFUSED_STATE


# ---- drive alarms, limits, encoders -------------------------------------------------------
@pytest.mark.parametrize("where", ["enabled", "disabled", "idle", "estop"])
def test_drive_alarm_latched_in_any_state(bench: Bench, where: str) -> None:
    """Spec point (c): a drive alarm latches DRIVE_ALARM_i in every state (FAULT from IDLE,
    DISABLED, ENABLED; ESTOP stays ESTOP and becomes FAULT on ESTOP_CLEAR), with an EVENT."""
    b = bench
    if where != "idle":
        b.enabled()
    if where == "disabled":
        b.one(M.DISABLE)
    if where == "estop":
        b.one(M.ESTOP, reason=0)
    b.inputs = 1 << 2  # ALM of joint 2
    (ev,) = b.tick()
    assert ev.reply == R.EVENT and ev.fault_flags & proto.Fault.DRIVE_ALARM_2
    assert ev.mcu_state == (S.ESTOP if where == "estop" else S.FAULT)
    if where == "estop":
        assert b.one(M.ESTOP_CLEAR).mcu_state == S.FAULT
    assert b.one(M.DISABLE).reply == R.REFUSED_FAULT  # alarm still active
    b.inputs = 0
    b.tick()
    st = b.one(M.DISABLE)
    assert st.mcu_state == (S.IDLE if where == "idle" else S.DISABLED)
    assert st.fault_flags == 0


def test_joint_limit_recovery(bench: Bench) -> None:
    """Spec point (d): a joint resting beyond its hard limit can be driven back. ENABLE is
    accepted with that joint in recovery (LIMIT_RECOVERY): only torque back into the range is
    output for it; once inside, leaving again trips JOINT_LIMIT."""
    b = make(bench, hard_velocity=math.inf)  # the test moves the joint in jumps
    try:
        _joint_limit_recovery(b.enabled())
    finally:
        b.close()


def _joint_limit_recovery(b: Bench) -> None:
    _, hi = limit_q()
    b.q = [hi + 0.1, 0.4, 0.4, 0.4]
    (ev,) = b.tick()
    assert ev.fault_flags & proto.Fault.JOINT_LIMIT and ev.mcu_state == S.FAULT
    assert b.one(M.DISABLE).mcu_state == S.DISABLED  # acknowledged, joint still outside
    b.stopped()
    st = b.enable()
    b.release_brake()
    assert st.mcu_state == S.ENABLED and st.fault_flags & proto.Fault.LIMIT_RECOVERY
    assert b.mcu.status().state == S.ENABLED  # no trip while in recovery
    b.torque([0.5, 0.5, 0.5, 0.5])  # outward (q > upper, +torque): withheld on joint 1
    assert b.mcu.torque == (0.0, 0.5, 0.5, 0.5)
    b.torque([-0.5, 0.5, 0.5, 0.5])  # inward: output
    assert b.mcu.torque == (-0.5, 0.5, 0.5, 0.5)
    b.q = [hi - 0.05, 0.4, 0.4, 0.4]  # back inside
    b.tick()
    assert not b.torque([-0.1] * 4).fault_flags & proto.Fault.LIMIT_RECOVERY
    b.q = [hi + 0.05, 0.4, 0.4, 0.4]
    (ev,) = b.tick()
    assert ev.fault_flags & proto.Fault.JOINT_LIMIT and ev.mcu_state == S.FAULT


def test_hard_joint_limit(bench: Bench) -> None:
    b = bench.enabled()
    b.q = [0.4, DESC.joint_lower - 0.2, 0.4, 0.4]
    (ev,) = b.tick()
    assert ev.fault_flags & proto.Fault.JOINT_LIMIT and ev.mcu_state == S.FAULT


def test_velocity_is_the_difference_of_counts(bench: Bench) -> None:
    """dq on the wire: the joint counts differenced over one tick (the sensor model of the
    simulated paper rig)."""
    b = make(bench, timer_counts_per_rev=16000)
    try:
        b.enabled()
        b.q = [0.4 + 2 * math.tau / 16000, 0.4, 0.4 - 3 * math.tau / 16000, 0.4]
        b.tick()
        dq = b.one(M.HEARTBEAT).dq
        step = math.tau / 16000 / DT
        assert dq == pytest.approx([2 * step, 0.0, -3 * step, 0.0], rel=1e-6)
    finally:
        b.close()


def test_overspeed(bench: Bench) -> None:
    b = bench.enabled()
    b.q = [0.4 + 1.6 * DESC.max_joint_velocity * DT * 1.5, 0.4, 0.4, 0.4]
    (ev,) = b.tick()
    assert ev.fault_flags & proto.Fault.OVERSPEED and ev.mcu_state == S.FAULT


def test_encoder_error(bench: Bench) -> None:
    b = bench.enabled()
    b.inputs = 1 << 5
    (ev,) = b.tick()
    assert ev.fault_flags & proto.Fault.ENCODER and ev.mcu_state == S.FAULT
    assert b.one(M.DISABLE).reply == R.REFUSED_FAULT
    b.inputs = 0
    b.tick()
    assert b.one(M.DISABLE).mcu_state == S.DISABLED


def test_new_session_never_inherits_enable(bench: Bench) -> None:
    """A HELLO mid-session: DISABLED at once, the controlled stop, servo off at its end."""
    b = bench.enabled()
    b.torque(0.4)
    ack = b.hello()
    assert ack.mcu_state == S.DISABLED and b.mcu.status().mode == proto.Mode.STOP
    assert b.torque(0.4).reply == R.REFUSED_STATE
    b.stopped()
    assert b.mcu.torque == (0.0,) * 4 and not b.mcu.servo_on


def test_rx_errors_reported(bench: Bench) -> None:
    b = bench.enabled()
    good = proto.encode(M.HEARTBEAT, 99)
    bad = bytearray(good)
    bad[7] ^= 0xFF
    (st,) = b.raw(bytes(bad) * 3 + good)
    assert st.rx_bad_frames == 3 and st.fault_flags & proto.Fault.RX_ERROR
    assert not b.one(M.HEARTBEAT).fault_flags & proto.Fault.RX_ERROR


def test_plant_fault(bench: Bench) -> None:
    b = bench.enabled()
    (ev,) = b.parser.feed(b.mcu.plant_fault(b.now_us))
    assert ev.mcu_state == S.FAULT and ev.fault_flags & proto.Fault.PLANT


def test_refused_configuration(bench: Bench) -> None:
    from delta4_env.app.emulation.mcu import McuConfig

    with pytest.raises(ValueError, match="watchdog_periods"):
        McuConfig(watchdog_periods=0)
    with pytest.raises(ValueError, match="enc_sign"):
        McuConfig(enc_sign=(1, 1, 0, 1))
    assert np.isfinite(bench.config.velocity_scale)
