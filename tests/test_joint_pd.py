"""The one joint PD(+I) law (delta4_env/control/joint_pd.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta4_env import observation
from delta4_env.control.joint_pd import JointPD, pd_torque
from delta4_env.description import load
from delta4_env.env import Delta4TrackEnv
from delta4_env.evaluation import run_episode

DESC = load()


def test_the_law_and_its_units():
    pd = JointPD(kp=10.0, kd=0.5, description=DESC)
    q, dq = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, 0.0, -1.0, 0.5])
    q_ref, dq_ref = np.full(4, 0.2), np.zeros(4)
    np.testing.assert_allclose(pd.torque(q, dq, q_ref, dq_ref), 10 * (q_ref - q) - 0.5 * dq)
    obs = np.zeros(observation.SIZE)
    obs[observation.Q], obs[observation.DQ], obs[observation.Q_REF] = q, dq, q_ref
    action, _ = pd.predict(obs)
    expected = np.clip((10 * (q_ref - q) - 0.5 * dq) / DESC.command_full_scale_torque, -1, 1)
    np.testing.assert_allclose(action, expected, rtol=1e-6)
    batch, _ = pd.predict(np.stack([obs, obs]))
    np.testing.assert_allclose(batch, np.stack([action, action]))


def test_default_gains_are_table_1s_pid_through_the_units_reading():
    pd = JointPD(description=DESC)
    nm_per_v_deg = DESC.command_full_scale_torque / DESC.command_full_scale_volts * 180 / math.pi
    assert pd.kp == pytest.approx(40.0 * nm_per_v_deg) and pd.kd == pytest.approx(
        0.2 * nm_per_v_deg
    )


def test_integral_is_clamped():
    pd = JointPD(kp=0.0, kd=0.0, ki=100.0, integral_limit=0.01, dt=1e-3, description=DESC)
    for _ in range(1000):
        tau = pd.torque(np.zeros(4), np.zeros(4), np.ones(4), np.zeros(4))
    np.testing.assert_allclose(tau, 100.0 * 0.01)


@pytest.mark.parametrize("bad", [{"kp": -1.0}, {"kd": math.nan}, {"ki": "1"}])
def test_bad_gains_are_refused(bad):
    with pytest.raises(ValueError, match="joint PD gain"):
        JointPD(description=DESC, **bad)


def test_it_tracks_the_circle_in_the_env():
    env = Delta4TrackEnv(backend="analytic", duration=2.0, disturbance="none")
    try:
        result = run_episode(env, JointPD(description=env.description), seed=0)
    finally:
        env.close()
    assert not result.terminated and max(result.tracking_rmse_deg) < 0.5


def test_the_kernel_broadcasts():
    q = np.zeros((3, 4))
    out = pd_torque(q, q, q + 1.0, q, 2.0, 0.0)
    np.testing.assert_allclose(out, 2.0)
