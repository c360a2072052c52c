"""On the real rig. Skipped unless DELTA4_RIG_PORT names the MCU's serial port.

    DELTA4_RIG_PORT=/dev/ttyACM0 pytest -m hardware tests/hardware -s

Without further opt-in every test keeps the commanded torque at zero (drives enabled, or not).
``DELTA4_RIG_ALLOW_TORQUE=1`` adds the direction check (a small PD move per joint at 20 % of the
peak torque); ``DELTA4_RIG_OPERATOR=1`` adds the e-stop button test, which waits for an operator
to press and release the button. Follow docs/hardware-bringup.md: these are its steps 3-8.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from delta4_env import description
from delta4_env.backends.serial import protocol as proto
from delta4_env.backends.serial.backend import Lifecycle, SerialBackend
from delta4_env.errors import BackendError

PORT = os.environ.get("DELTA4_RIG_PORT")
ALLOW_TORQUE = os.environ.get("DELTA4_RIG_ALLOW_TORQUE") == "1"
OPERATOR = os.environ.get("DELTA4_RIG_OPERATOR") == "1"
DESC = description.load()
S = proto.McuState

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(not PORT, reason="real rig: set DELTA4_RIG_PORT=/dev/ttyACM0 to run"),
    pytest.mark.timeout(60),
]


@pytest.fixture
def rig():
    host = SerialBackend.from_port(PORT, DESC, 1e-3, reset_tolerance=None, torque_scale=0.2)
    host.configure()
    if host.mcu_state == S.ESTOP:  # left latched by the previous session's close()
        host.clear_estop()
    yield host
    host.close()  # e-stop on the way out


def _hold_zero(host: SerialBackend, seconds: float) -> None:
    for _ in range(round(seconds / host.control_dt)):
        host.step(np.zeros(4))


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


def test_first_enable_at_zero_torque(rig: SerialBackend) -> None:
    rig.activate()
    _hold_zero(rig, 1.0)
    assert rig.state == Lifecycle.ACTIVE and rig.mcu_state == S.ENABLED
    assert np.all(rig.applied_torque == 0.0)
    rig.deactivate()
    assert rig.mcu_state == S.DISABLED


def test_loop_timing_at_1khz(rig: SerialBackend) -> None:
    rig.activate()
    _hold_zero(rig, 2.0)
    s = rig.timing_stats()
    rig.deactivate()
    print(s)
    assert s["overruns"] <= 0.01 * s["steps"]
    assert s["missed_replies"] <= 0.01 * s["steps"]
    assert s["period_p99_ms"] < 1.5
    assert s["mcu_bad_frames"] == 0 and s["host_bad_frames"] == 0


def test_watchdog(rig: SerialBackend) -> None:
    rig.activate()
    _hold_zero(rig, 0.1)
    time.sleep(0.05)  # the host stalls on purpose
    with pytest.raises(BackendError, match="WATCHDOG"):
        rig.step(np.zeros(4))
    latency = rig.watchdog_latency_mcu()
    n = rig.info.watchdog_periods
    print(f"watchdog latency (MCU clock): {latency * 1e3:.3f} ms")
    assert latency is not None and n * 1e-3 < latency <= (n + 1) * 1e-3 + 2e-4


def test_estop_latched_until_clear(rig: SerialBackend) -> None:
    rig.activate()
    _hold_zero(rig, 0.05)
    rig.estop()
    assert rig.mcu_state == S.ESTOP
    with pytest.raises(BackendError, match="e-stop latched"):
        rig.activate()
    rig.reconnect()
    assert rig.mcu_state == S.ESTOP
    rig.clear_estop()
    rig.activate()
    _hold_zero(rig, 0.05)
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
        rig.step(15.0 * (target - q) + 10.0 * integral - 0.3 * dq)
    q = rig.joint_state()[0]
    rig.deactivate()
    moved = q - q0
    print(f"joint {joint + 1}: moved {np.degrees(moved).round(3).tolist()} deg")
    assert moved[joint] > math.radians(0.5)
    assert np.abs(np.delete(moved, joint)).max() < abs(moved[joint])
