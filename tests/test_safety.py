"""The command safety layer: saturation, soft position limits, velocity limit, refusals, flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta4_env import description
from delta4_env.safety import FLAG_POSITION, FLAG_TORQUE, FLAG_VELOCITY, SafetyLimits

LIMITS = SafetyLimits(torque=3.8, lower=-0.5, upper=1.3, velocity=20.0)
Q_MID = np.full(4, 0.4)
DQ_ZERO = np.zeros(4)


def test_flags_are_distinct_bits():
    flags = [FLAG_TORQUE, FLAG_POSITION, FLAG_VELOCITY]
    assert all(f > 0 and f & (f - 1) == 0 for f in flags)  # powers of two
    assert sum(flags) == FLAG_TORQUE | FLAG_POSITION | FLAG_VELOCITY


def test_from_description_derives_the_limits():
    desc = description.load()
    limits = SafetyLimits.from_description(desc)
    assert limits.torque == desc.command_full_scale_torque  # where the MCU clamps
    assert limits.lower == pytest.approx(desc.joint_lower + math.radians(2.0))
    assert limits.upper == pytest.approx(desc.joint_upper - math.radians(2.0))
    assert limits.velocity == desc.max_joint_velocity
    half = SafetyLimits.from_description(desc, soft_margin=0.1, torque_scale=0.5)
    assert half.torque == 0.5 * desc.command_full_scale_torque
    assert half.upper == pytest.approx(desc.joint_upper - 0.1)
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="torque_scale"):
            SafetyLimits.from_description(desc, torque_scale=bad)


def test_command_inside_the_limits_passes_unchanged():
    tau = np.array([1.0, -2.0, 3.79, -3.8])
    safe, flags = LIMITS.limit(tau, Q_MID, DQ_ZERO)
    np.testing.assert_array_equal(safe, tau)
    assert flags == 0
    assert safe is not tau  # a fresh array: the caller's command is not aliased


def test_saturation_at_peak_torque():
    tau = np.array([5.0, -10.0, 3.8, 1e9])
    safe, flags = LIMITS.limit(tau, Q_MID, DQ_ZERO)
    np.testing.assert_array_equal(safe, [3.8, -3.8, 3.8, 3.8])
    assert flags == FLAG_TORQUE
    np.testing.assert_array_equal(tau, [5.0, -10.0, 3.8, 1e9])  # input untouched


def test_soft_upper_limit_drops_outward_torque_only():
    q = np.array([1.31, 1.31, 1.29, 1.31])  # joints 1, 2, 4 past the upper soft limit
    tau = np.array([2.0, -2.0, 2.0, 0.0])
    safe, flags = LIMITS.limit(tau, q, DQ_ZERO)
    # joint 1 pushes further out: dropped; joint 2 pulls back in: kept; joint 3 is inside
    np.testing.assert_array_equal(safe, [0.0, -2.0, 2.0, 0.0])
    assert flags == FLAG_POSITION


def test_soft_lower_limit_drops_outward_torque_only():
    q = np.array([-0.51, -0.51, -0.49, 0.0])
    tau = np.array([-1.0, 1.0, -1.0, -1.0])
    safe, flags = LIMITS.limit(tau, q, DQ_ZERO)
    np.testing.assert_array_equal(safe, [0.0, 1.0, -1.0, -1.0])
    assert flags == FLAG_POSITION


def test_velocity_limit_drops_torque_that_speeds_the_joint_up():
    dq = np.array([21.0, 21.0, -21.0, -21.0])
    tau = np.array([1.0, -1.0, -1.0, 1.0])
    safe, flags = LIMITS.limit(tau, Q_MID, dq)
    np.testing.assert_array_equal(safe, [0.0, -1.0, 0.0, 1.0])  # braking torque is kept
    assert flags == FLAG_VELOCITY
    # exactly at the limit is allowed
    safe, flags = LIMITS.limit(np.ones(4), Q_MID, np.full(4, 20.0))
    np.testing.assert_array_equal(safe, np.ones(4))
    assert flags == 0


def test_flags_combine_and_saturation_happens_before_the_position_check():
    q = np.array([1.31, 0.0, 0.0, 0.0])
    dq = np.array([0.0, 25.0, 0.0, 0.0])
    tau = np.array([9.0, 2.0, -9.0, 0.5])
    safe, flags = LIMITS.limit(tau, q, dq)
    np.testing.assert_array_equal(safe, [0.0, 0.0, -3.8, 0.5])
    assert flags == FLAG_TORQUE | FLAG_POSITION | FLAG_VELOCITY
    assert flags & FLAG_TORQUE and flags & FLAG_POSITION and flags & FLAG_VELOCITY


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_raises(bad):
    tau = np.array([0.0, 1.0, bad, 0.0])
    with pytest.raises(ValueError, match="finite"):
        LIMITS.limit(tau, Q_MID, DQ_ZERO)


@pytest.mark.parametrize("shape", [(3,), (5,), (4, 1), (2, 4)])
def test_misshaped_command_raises(shape):
    with pytest.raises(ValueError, match="shape"):
        LIMITS.limit(np.zeros(shape), Q_MID, DQ_ZERO)


def test_list_input_is_accepted():
    safe, flags = LIMITS.limit([4, 0, 0, 0], Q_MID, DQ_ZERO)
    assert safe.dtype == np.float64
    np.testing.assert_array_equal(safe, [3.8, 0, 0, 0])
    assert flags == FLAG_TORQUE
