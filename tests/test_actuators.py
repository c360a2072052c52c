"""The drive chain (delta4_env/actuators.py): transport delay, analog gain/offset, torque lag."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from delta4_env.actuators import DriveChain
from delta4_env.disturbances import Disturbances
from delta4_env.env import Delta4TrackEnv

T = 1e-3


def run(chain: DriveChain, commands: np.ndarray) -> np.ndarray:
    return np.array([chain(c) for c in commands])


def test_the_identity_chain_is_skipped():
    assert not DriveChain(Disturbances(), T).active


def test_a_whole_period_delay_shifts_by_one():
    chain = DriveChain(Disturbances(loop_delay=2e-3), T)
    cmds = np.arange(1, 7, dtype=float)[:, None] * np.ones(4)
    out = run(chain, cmds)
    np.testing.assert_allclose(out[:, 0], [1, 1, 1, 2, 3, 4])  # primed with the first


def test_a_fractional_delay_averages_over_the_period():
    chain = DriveChain(Disturbances(loop_delay=0.25e-3), T)
    out = run(chain, np.array([[0.0] * 4, [4.0] * 4, [4.0] * 4]))
    np.testing.assert_allclose(out[:, 0], [0.0, 3.0, 4.0])  # 3/4 of the period at the new one


def test_gain_and_offset_per_drive():
    chain = DriveChain(Disturbances(drive_gain=(1, 0.9, 1.1, 1), drive_offset=(0, 0, 0, 0.02)), T)
    np.testing.assert_allclose(chain(np.ones(4)), [1.0, 0.9, 1.1, 1.02])


def test_the_lag_is_the_exact_first_order_response():
    tau_d = 2e-3
    chain = DriveChain(Disturbances(drive_lag=tau_d), T)
    chain(np.zeros(4))  # primes at rest
    out = run(chain, np.ones((5, 4)))
    # average over period k of 1 - exp(-t/tau_d): 1 - (tau_d/T) e^{-kT/tau_d} (1 - e^{-T/tau_d})
    k = np.arange(5)
    expected = 1 - (tau_d / T) * np.exp(-k * T / tau_d) * (1 - math.exp(-T / tau_d))
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-12)


@pytest.mark.parametrize(
    ("field", "value"), [("loop_delay", -1e-3), ("drive_lag", math.nan), ("loop_delay", 1.0)]
)
def test_bad_chains_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        DriveChain(dataclasses.replace(Disturbances(), **{field: value}), T)


def test_in_the_env_a_slow_drive_costs_tracking():
    import baselines
    from delta4_env.evaluation import run_episode

    def rmse(dist: Disturbances) -> float:
        env = Delta4TrackEnv(backend="analytic", duration=1.0, disturbance=dist)
        try:
            return run_episode(env, baselines.make("pid", dt=env.dt), seed=0).mean_tracking_deg
        finally:
            env.close()

    ideal = rmse(Disturbances())
    slow = rmse(Disturbances(drive_lag=3e-3, loop_delay=2e-3))
    assert slow > 1.05 * ideal
