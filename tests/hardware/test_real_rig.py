"""On the real rig. Skipped unless DELTA4_RIG_PORT names the MCU's serial port.

    DELTA4_RIG_PORT=/dev/ttyACM0 pytest -m hardware tests/hardware -s

Protocol version 4: the arms are gravity loaded, so no test commands zero torque with the
brakes released. After ``activate()`` the MCU holds the pose (its hold, ENABLE's gravity from
the model); the tests that send TORQUE hold the pose with the model's gravity plus a gentle PD
(the safety clamp at 0.8 x the full scale: above the 0.84 N*m peak gravity).
``DELTA4_RIG_ALLOW_TORQUE=1`` adds the direction check (a small PD move per joint);
``DELTA4_RIG_OPERATOR=1`` adds the e-stop button test, which waits for an operator to press and
release the button; ``DELTA4_RIG_BRAKE_LOAD=1`` the brake holding check (step 9: the payload
of ``scripts/brake_check.py`` hung at the platform, drives off). Follow
docs/hardware-bringup.md: these are its steps 3-9. Rehearse against ``delta4 hil --mcu c
--backend analytic`` (``--description`` the file ``scripts/brake_check.py --write-description``
writes, for the brake check).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from delta4_env import description
from delta4_env.backends.analytic.model import gravity_torque
from delta4_env.backends.serial import protocol as proto
from delta4_env.backends.serial.backend import SerialBackend
from delta4_env.errors import BackendError

PORT = os.environ.get("DELTA4_RIG_PORT")
ALLOW_TORQUE = os.environ.get("DELTA4_RIG_ALLOW_TORQUE") == "1"
OPERATOR = os.environ.get("DELTA4_RIG_OPERATOR") == "1"
BRAKE_LOAD = os.environ.get("DELTA4_RIG_BRAKE_LOAD") == "1"
BRAKE_SECONDS = float(os.environ.get("DELTA4_RIG_BRAKE_SECONDS", "60"))
DESC = description.load()
S = proto.McuState

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(not PORT, reason="real rig: set DELTA4_RIG_PORT=/dev/ttyACM0 to run"),
    pytest.mark.timeout(60),
]


@pytest.fixture
def rig():
    host = SerialBackend.from_port(PORT, DESC, 1e-3, reset_tolerance=None, torque_scale=0.8)
    host.configure()
    if host.mcu_state == S.ESTOP:  # left latched by the previous session's close()
        host.clear_estop()
    yield host
    host.close()  # e-stop on the way out


def _q(st: proto.Message) -> np.ndarray:
    return np.asarray(st.counts, dtype=float) * DESC.encoder_resolution


def _hold_pose(host: SerialBackend, seconds: float) -> None:
    """TORQUE at every period: the model's gravity at the pose of the first call plus a gentle
    PD around it (the first TORQUE takes over from the MCU's hold, rate-limited)."""
    q0 = host.joint_state()[0]
    g = gravity_torque(DESC, q0)
    for _ in range(round(seconds / host.control_dt)):
        q, dq = host.joint_state()
        host.step(g + 15.0 * (q0 - q) - 0.3 * dq)


def _poll_for(host: SerialBackend, seconds: float, every: float = 0.01) -> list[proto.Message]:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out.append(host.poll())
        time.sleep(every)
    return out


def test_handshake(rig: SerialBackend) -> None:
    info = rig.info
    assert info.version == proto.PROTOCOL_VERSION and info.schema_hash == proto.SCHEMA_HASH
    assert info.control_period_us == 1000 and info.n_joints == 4
    assert info.encoder_bits == DESC.encoder_bits
    assert 1 <= info.watchdog_periods <= 10
    assert 0 < info.torque_limit <= DESC.peak_torque * 1.001
    print(f"MCU: {info}")


def test_encoders_plausible_and_still(rig: SerialBackend) -> None:
    q1, dq1 = rig.joint_state()
    time.sleep(0.2)
    q2, _ = rig.joint_state()
    margin = math.radians(10.0)
    assert np.all(q1 > DESC.joint_lower - margin) and np.all(q1 < DESC.joint_upper + margin)
    assert np.abs(q2 - q1).max() < math.radians(0.5), "joints moving while disabled?"
    assert np.abs(dq1).max() < 0.05
    print(f"q = {np.degrees(q1).round(3).tolist()} deg")


def test_first_enable_holds(rig: SerialBackend) -> None:
    """ENABLE holds the pose under power (v4: no uncommanded zero): 1 s of HEARTBEATs only,
    the arm within 0.2 deg of the pose at ENABLE, the brake released; DISABLE then ends in the
    controlled stop, braked at standstill within 0.2 deg (or a powered hold without a brake)."""
    q0 = rig.joint_state()[0]
    rig.activate()
    sts = _poll_for(rig, 1.0)
    sag = max(np.degrees(np.abs(_q(st) - q0)).max() for st in sts)
    print(f"hold after ENABLE: sag {sag:.3f} deg, torque {np.round(sts[-1].tau_applied, 3)}")
    assert rig.mcu_state == S.ENABLED and sts[-1].mode == proto.Mode.HOLD
    assert sts[-1].brake in (proto.Brake.RELEASED, proto.Brake.NONE)
    assert sag <= 0.2
    rig.deactivate()
    sts = _poll_for(rig, 0.6)
    last = sts[-1]
    sag = max(np.degrees(np.abs(_q(st) - q0)).max() for st in sts)
    print(f"after DISABLE: mode {proto.Mode(last.mode).name}, brake "
          f"{proto.Brake(last.brake).name}, sag {sag:.3f} deg")  # fmt: skip
    if last.brake == proto.Brake.NONE:
        assert last.mode == proto.Mode.HOLD
    else:
        assert last.mode == proto.Mode.OFF and last.brake == proto.Brake.ENGAGED
    assert sag <= 0.2


def test_torque_scaling_static_hold(rig: SerialBackend) -> None:
    """Step 9b: the drives' torque scaling. The MCU's hold (an integrator) settles on the torque
    that holds the arm still; against the model's gravity at that pose the ratio must be 1 +-
    0.1 on every joint (a drive left at its default 8 V = 3.8 N*m reads 0.34)."""
    rig.activate()
    sts = _poll_for(rig, 2.0)
    late = sts[len(sts) // 2 :]
    tau = np.mean([st.tau_applied for st in late], axis=0)
    q = np.mean([_q(st) for st in late], axis=0)
    g = gravity_torque(DESC, q)
    ratio = tau / g
    print(f"static hold at q = {np.degrees(q).round(2)} deg: tau {tau.round(3)} N*m, "
          f"model {g.round(3)} N*m, ratio {ratio.round(3)}")  # fmt: skip
    rig.deactivate()
    assert np.all(np.abs(ratio - 1.0) <= 0.1)


@pytest.mark.skipif(
    not BRAKE_LOAD,
    reason="needs the brake test payload hung at the platform: DELTA4_RIG_BRAKE_LOAD=1",
)
def test_brake_holds_the_test_load(rig: SerialBackend) -> None:
    """Step 9a: drives off, brakes engaged, the payload of scripts/brake_check.py at the
    platform (each joint loaded with 1.2 x the 0.84 N*m peak gravity): no joint moves more
    than 0.2 deg (backlash and the disc's compliance) over DELTA4_RIG_BRAKE_SECONDS (60 s)."""
    assert rig.mcu_state in (S.DISABLED, S.IDLE)
    st = rig.poll()
    assert st.mode == proto.Mode.OFF and st.brake in (proto.Brake.ENGAGED,)
    q0 = _q(st)
    sts = _poll_for(rig, BRAKE_SECONDS, every=0.1)
    moved = max(np.degrees(np.abs(_q(s) - q0)).max() for s in sts)
    print(f"brake under the test load for {BRAKE_SECONDS:.0f} s: moved {moved:.3f} deg")
    assert moved <= 0.2


def test_loop_timing_at_1khz(rig: SerialBackend) -> None:
    rig.activate()
    _hold_pose(rig, 2.0)
    s = rig.timing_stats()
    rig.deactivate()
    print(s)
    assert s["overruns"] <= 0.01 * s["steps"]
    assert s["missed_replies"] <= 0.01 * s["steps"]
    assert s["period_p99_ms"] < 1.5
    assert s["mcu_bad_frames"] == 0 and s["host_bad_frames"] == 0


def test_watchdog(rig: SerialBackend) -> None:
    rig.activate()
    _hold_pose(rig, 0.1)
    time.sleep(0.05)  # the host stalls on purpose
    with pytest.raises(BackendError, match="WATCHDOG"):
        rig.step(gravity_torque(DESC, rig.joint_state()[0]))
    latency = rig.watchdog_latency_mcu()
    n = rig.info.watchdog_periods
    print(f"watchdog latency (MCU clock): {latency * 1e3:.3f} ms")
    assert latency is not None and n * 1e-3 < latency <= (n + 1) * 1e-3 + 2e-4


def test_estop_latched_until_clear(rig: SerialBackend) -> None:
    rig.activate()
    _hold_pose(rig, 0.05)
    rig.estop()
    assert rig.mcu_state == S.ESTOP
    with pytest.raises(BackendError, match="e-stop latched"):
        rig.activate()
    rig.reconnect()
    assert rig.mcu_state == S.ESTOP
    rig.clear_estop()
    rig.activate()
    _hold_pose(rig, 0.05)
    rig.deactivate()


@pytest.mark.skipif(not OPERATOR, reason="needs an operator at the e-stop: DELTA4_RIG_OPERATOR=1")
def test_estop_button(rig: SerialBackend) -> None:
    print("\n>>> press the e-stop button within 20 s")
    end = time.monotonic() + 20
    while time.monotonic() < end and not rig.fault_flags & proto.Fault.ESTOP_BUTTON:
        rig.joint_state()
        time.sleep(0.05)
    assert rig.fault_flags & proto.Fault.ESTOP_BUTTON and rig.mcu_state == S.ESTOP
    with pytest.raises(BackendError, match="still pressed"):
        rig.clear_estop()
    print(">>> release it within 20 s")
    end = time.monotonic() + 20
    while time.monotonic() < end:
        try:
            rig.clear_estop()
            break
        except BackendError:
            time.sleep(0.1)
    assert rig.mcu_state == S.DISABLED


@pytest.mark.skipif(not ALLOW_TORQUE, reason="moves the robot: DELTA4_RIG_ALLOW_TORQUE=1")
@pytest.mark.parametrize("joint", [0, 1, 2, 3])
def test_direction(rig: SerialBackend, joint: int) -> None:
    """A +2 deg PD step on one joint (others held) must move that joint towards +q (down)."""
    rig.activate()
    q0 = rig.joint_state()[0]
    target = q0.copy()
    target[joint] += math.radians(2.0)
    integral = np.zeros(4)
    for _ in range(500):
        q, dq = rig.joint_state()
        if np.abs(q - q0).max() > math.radians(10.0):
            rig.estop()
            pytest.fail(f"joint moved > 10 deg: sign error? q = {np.degrees(q).round(2)}")
        integral += 1e-3 * (target - q)
        rig.step(gravity_torque(DESC, q) + 15.0 * (target - q) + 10.0 * integral - 0.3 * dq)
    q = rig.joint_state()[0]
    rig.deactivate()
    moved = q - q0
    print(f"joint {joint + 1}: moved {np.degrees(moved).round(3).tolist()} deg")
    assert moved[joint] > math.radians(0.5)
    assert np.abs(np.delete(moved, joint)).max() < abs(moved[joint])
