"""The one friction law (delta4_env/friction.py): Coulomb, Stribeck breakaway, viscous, ripple."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta4_env import description
from delta4_env.backends.base import PlantConfig
from delta4_env.friction import joint_loss_batch, joint_loss_torque

DESC = description.load()


def plant(**kw) -> PlantConfig:
    return PlantConfig(DESC, **kw)


def test_coulomb_viscous_ripple_as_written():
    p = plant(coulomb=(0.1,) * 4, viscous=(0.02,) * 4, ripple_amplitude=(0.3,) * 4,
              ripple_periods=24, ripple_phase=(0.5,) * 4)  # fmt: skip
    q, dq = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, -0.5, 1e-4, 0.0])
    expected = 0.1 * np.tanh(dq / 0.002) + 0.02 * dq + 0.3 * np.sin(24 * q + 0.5)
    np.testing.assert_allclose(joint_loss_torque(q, dq, p.loss_parameters), expected, rtol=1e-14)


def test_stribeck_breakaway_raises_the_static_friction_only_near_rest():
    p = plant(coulomb=(0.05,) * 4, breakaway=(0.03,) * 4, breakaway_velocity=0.02)
    slow = joint_loss_torque(np.zeros(4), np.full(4, 0.02 * 0.05), p.loss_parameters)
    fast = joint_loss_torque(np.zeros(4), np.full(4, 1.0), p.loss_parameters)
    # at dq = 0.001 rad/s tanh(0.5) of (0.05 + 0.03): near the static level; fast: Coulomb only
    np.testing.assert_allclose(slow, (0.05 + 0.03 * math.exp(-0.0025)) * math.tanh(0.5))
    np.testing.assert_allclose(fast, 0.05, rtol=1e-9)


@pytest.mark.parametrize("dq", [-0.3, -0.01, -1e-4, 0.0, 5e-4, 0.015, 0.4])
def test_the_slope_is_the_derivative(dq: float):
    p = plant(coulomb=(0.05,) * 4, viscous=(0.01,) * 4, breakaway=(0.04,) * 4)
    rows = np.ascontiguousarray(np.broadcast_to(p.loss_parameters, (1, p.loss_parameters.size)))
    q = np.zeros((1, 4))
    h = 1e-7
    _, slope = joint_loss_batch(q, np.full((1, 4), dq), rows)
    up, _ = joint_loss_batch(q, np.full((1, 4), dq + h), rows)
    down, _ = joint_loss_batch(q, np.full((1, 4), dq - h), rows)
    np.testing.assert_allclose(slope, (up - down) / (2 * h), rtol=1e-5, atol=1e-6)


def test_bad_velocities_are_refused():
    with pytest.raises(ValueError, match="breakaway_velocity"):
        plant(breakaway_velocity=0.0)
    with pytest.raises(ValueError, match="stribeck_velocity"):
        plant(stribeck_velocity=-1.0)
