"""Kinematics: IK (eq 3, corrected sign), FK (eq 4), Jacobian, exact joint rates, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta4_env import description, kinematics, trajectories
from delta4_env.errors import KinematicsError, UnreachablePoseError

DESC = description.load()
HOME = np.asarray(DESC.home_pose, dtype=float)
LOW = np.array([-0.12, -0.12, -0.58, -0.5])
HIGH = np.array([0.12, 0.12, -0.42, 0.5])


def reachable_poses(n: int, seed: int) -> np.ndarray:
    """``n`` random poses in the test box for which the IK has a root (unreachable ones dropped)."""
    rng = np.random.default_rng(seed)
    candidates = rng.uniform(LOW, HIGH, size=(int(1.5 * n), 4))
    kept = []
    for x in candidates:
        try:
            kinematics.inverse(DESC, x)
        except UnreachablePoseError:
            continue
        kept.append(x)
    assert len(kept) >= n, f"only {len(kept)} of {len(candidates)} poses reachable"
    return np.array(kept[:n])


POSES = reachable_poses(1000, seed=7)


def circle_q(t: np.ndarray) -> np.ndarray:
    x, _, _ = trajectories.circle().sample(t)
    return kinematics.inverse(DESC, x)


# ---- IK / FK round trip ----------------------------------------------------------------------


def g_minus_f(x: np.ndarray) -> np.ndarray:
    """min_i |G_i - F_i| (..,): where it is ~0, eq (3)'s atan2 is 0/0 (see the bug tests)."""
    _, F, G = kinematics.ik_coefficients(DESC, x)
    return np.abs(G - F).min(axis=-1)


def test_ik_then_fk_returns_the_pose_on_1000_random_poses():
    assert len(POSES) >= 1000
    q = kinematics.inverse(DESC, POSES)
    assert q.shape == (len(POSES), 4) and np.all(np.isfinite(q))
    x, iterations = kinematics.forward(DESC, q)  # from the home pose
    assert iterations <= 30
    err = np.abs(x - POSES)
    assert err[:, :3].max() < 1e-9, f"position error {err[:, :3].max():.3g} m"
    # theta is the weakly coupled coordinate (dx/dq ~ 17 rad/rad): it shows the IK's rounding.
    # Away from the G = F degeneracy of eq (3) (BUG, see test_ik_is_accurate_near_g_equal_f)
    # the round trip holds to 1e-9 rad.
    good = g_minus_f(POSES) > 1e-5
    assert good.sum() >= 995
    assert err[good, 3].max() < 1e-9, f"theta error {err[good, 3].max():.3g} rad"
    assert np.abs(kinematics.closure_residual(DESC, POSES[good], q[good])).max() < 1e-11


def test_fk_round_trip_per_pose_matches_batched():
    q = kinematics.inverse(DESC, POSES[:20])
    batched, _ = kinematics.forward(DESC, q)
    for qi, xi, bi in zip(q, POSES[:20], batched, strict=True):
        single, _ = kinematics.forward(DESC, qi)
        np.testing.assert_allclose(single, xi, rtol=0, atol=1e-9)
        np.testing.assert_allclose(single, bi, rtol=0, atol=1e-9)


def test_fk_from_the_previous_pose_converges_in_at_most_5_iterations():
    traj = trajectories.circle()
    t = np.linspace(0.0, 10.0, 201)[1:]
    x_now, _, _ = traj.sample(t)
    x_prev, _, _ = traj.sample(t - 1e-3)  # ~1 ms of motion earlier
    q = kinematics.inverse(DESC, x_now)
    worst = 0
    for qi, prev, now in zip(q, x_prev, x_now, strict=True):
        x, iterations = kinematics.forward(DESC, qi, prev)
        worst = max(worst, iterations)
        np.testing.assert_allclose(x, now, rtol=0, atol=1e-9)
    print(f"FK from the previous pose: at most {worst} iterations")
    assert 1 <= worst <= 5


def test_fk_raises_kinematics_error_when_it_cannot_converge():
    q = kinematics.inverse(DESC, HOME)
    with pytest.raises(KinematicsError, match="did not converge"):
        kinematics.forward(DESC, q, np.array([0.1, 0.1, -0.45, 0.3]), max_iter=1)


# ---- the centre pose and the IK sign ---------------------------------------------------------


def test_centre_pose_gives_23_18_degrees_on_every_arm():
    q = kinematics.inverse(DESC, HOME)
    np.testing.assert_allclose(np.degrees(q), 23.18, atol=0.005)
    assert np.ptp(q) < 1e-12  # the same on every arm, by symmetry


def test_corrected_ik_sign_closes_the_loop_and_the_printed_plus_g2_does_not():
    E, F, G = kinematics.ik_coefficients(DESC, HOME)
    q = kinematics.inverse(DESC, HOME)
    # ours: a root of eq (2) and of the closure equations eq (1)
    assert np.abs(E * np.sin(q) + F * np.cos(q) + G).max() < 1e-12
    assert np.abs(kinematics.closure_residual(DESC, HOME, q)).max() < 1e-12
    # the paper's printed '+G^2' under the root
    q_printed = 2.0 * np.arctan2(-E - np.sqrt(E * E + F * F + G * G), G - F)
    q_printed = np.mod(q_printed + np.pi, 2 * np.pi) - np.pi  # wrapped as inverse() wraps
    np.testing.assert_allclose(np.degrees(q_printed), 65.2, atol=0.05)
    assert np.abs(E * np.sin(q_printed) + F * np.cos(q_printed) + G).min() > 1e-3
    gap = np.abs(kinematics.closure_residual(DESC, HOME, q_printed))
    assert gap.min() > 1e-3, f"'+G^2' root has closure residual {gap} m^2"


def test_ik_picks_the_elbow_out_branch_on_random_poses():
    """The other root of eq (2) (+sqrt) also closes the loop; ours is the one inside the limits."""
    q = kinematics.inverse(DESC, POSES)
    E, F, G = kinematics.ik_coefficients(DESC, POSES)
    other = 2.0 * np.arctan2(-E + np.sqrt(E * E + F * F - G * G), G - F)
    assert np.abs(kinematics.closure_residual(DESC, POSES, other)).max() < 1e-12
    assert np.all(np.abs(q - other) > 0.1)
    assert np.all(q > DESC.joint_lower) and np.all(q < DESC.joint_upper)


# ---- vectorization ---------------------------------------------------------------------------


def test_vectorized_ik_equals_per_pose_ik():
    batch = kinematics.inverse(DESC, POSES[:200])
    single = np.array([kinematics.inverse(DESC, x) for x in POSES[:200]])
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-14)
    # any leading batch shape
    grid = POSES[:24].reshape(2, 3, 4, 4)
    np.testing.assert_allclose(
        kinematics.inverse(DESC, grid), batch[:24].reshape(2, 3, 4, 4), rtol=0, atol=1e-14
    )


def test_ik_rejects_a_misshaped_pose():
    with pytest.raises(ValueError, match="shape"):
        kinematics.inverse(DESC, np.zeros(3))


# ---- unreachable poses -----------------------------------------------------------------------


def test_unreachable_pose_raises_naming_the_pose_and_time():
    x = np.tile(HOME, (5, 1))
    x[3] = [0.7, 0.0, -0.5, 0.0]  # 0.7 m off-centre: no arm reaches
    times = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    with pytest.raises(UnreachablePoseError) as info:
        kinematics.inverse(DESC, x, times)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "0.7, 0, -0.5, 0" in message
    assert "t = 0.75 s" in message
    assert "unreachable" in message


def test_theta_beyond_the_slide_limit_is_unreachable():
    x = np.array([0.0, 0.0, -0.5, 1.6])  # |s| = 0.032 m > 0.030 m
    with pytest.raises(UnreachablePoseError, match="slide limit"):
        kinematics.inverse(DESC, x, np.array(2.0))


def test_non_finite_pose_is_refused():
    with pytest.raises(UnreachablePoseError, match="non-finite"):
        kinematics.inverse(DESC, np.array([np.nan, 0.0, -0.5, 0.0]))


# ---- Jacobian and exact joint rates ----------------------------------------------------------


def test_jacobian_agrees_with_central_differences_of_the_ik():
    h = 1e-6
    for x in POSES[:25]:
        q = kinematics.inverse(DESC, x)
        J = kinematics.jacobian(DESC, x, q)
        fd = np.empty((4, 4))
        for j in range(4):
            step = np.zeros(4)
            step[j] = h
            fd[:, j] = (kinematics.inverse(DESC, x + step) - kinematics.inverse(DESC, x - step)) / (
                2 * h
            )
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6)


def test_joint_velocities_and_accelerations_agree_with_differences_along_the_circle():
    traj = trajectories.circle()
    t = np.linspace(0.0, 10.0, 101)
    x, xd, xdd = traj.sample(t)
    q = kinematics.inverse(DESC, x)
    dq = kinematics.joint_velocities(DESC, x, xd, q)
    ddq = kinematics.joint_accelerations(DESC, x, xd, xdd, q, dq)
    h = 1e-4
    dq_fd = (circle_q(t + h) - circle_q(t - h)) / (2 * h)
    h2 = 1e-3
    ddq_fd = (circle_q(t + h2) - 2 * q + circle_q(t - h2)) / h2**2
    np.testing.assert_allclose(dq, dq_fd, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ddq, ddq_fd, rtol=0, atol=1e-5)
    # and not trivially: the circle moves every joint
    assert np.abs(dq).max() > 0.05 and np.abs(ddq).max() > 0.02
    # q_dot = J x_dot
    J = kinematics.jacobian(DESC, x, q)
    np.testing.assert_allclose(dq, np.einsum("nij,nj->ni", J, xd), rtol=0, atol=1e-12)


def test_joint_rates_with_theta_motion_agree_with_differences():
    traj = trajectories.helix()  # moves X, Y, Z and theta
    t = np.linspace(0.0, 12.0, 61)
    x, xd, xdd = traj.sample(t)
    q = kinematics.inverse(DESC, x)
    dq = kinematics.joint_velocities(DESC, x, xd, q)
    ddq = kinematics.joint_accelerations(DESC, x, xd, xdd, q, dq)

    def qt(s: np.ndarray) -> np.ndarray:
        return kinematics.inverse(DESC, traj.sample(s)[0])

    h = 1e-4
    np.testing.assert_allclose(dq, (qt(t + h) - qt(t - h)) / (2 * h), rtol=0, atol=1e-7)
    h2 = 1e-3
    np.testing.assert_allclose(ddq, (qt(t + h2) - 2 * q + qt(t - h2)) / h2**2, rtol=0, atol=1e-5)


def test_elbow_points_sit_at_l1_from_the_motor_axis_and_rods_at_l2():
    q = kinematics.inverse(DESC, POSES[:50])
    elbows = kinematics.elbow_points(DESC, q)
    np.testing.assert_allclose(
        np.linalg.norm(elbows - DESC.base_points, axis=-1), DESC.upper_arm_length, rtol=1e-12
    )
    rods = kinematics.platform_points(DESC, POSES[:50]) - elbows
    np.testing.assert_allclose(np.linalg.norm(rods, axis=-1), DESC.lower_arm_length, rtol=1e-12)
    # q > 0 lowers the elbow
    assert np.all(kinematics.elbow_points(DESC, np.full(4, math.radians(10.0)))[:, 2] < 0)


# ---- regression: IK accuracy where G = F ------------------------------------------------------

# Where G_i = F_i, eq (3)'s t = (-E - sqrt(E^2 + F^2 - G^2)) / (G - F) is 0/0: the other root of
# the quadratic is q = 180 deg. Directly below home at Z* = -sqrt(L2^2 - (L1 - R + r)^2) every
# arm has G = F; the stable form t = (G + F) / (-E + sqrt(...)) gives 26.003 deg there.
Z_DEGENERATE = -math.sqrt(
    DESC.lower_arm_length**2
    - (DESC.upper_arm_length - DESC.base_radius + DESC.platform_radius) ** 2
)


def stable_ik(x: np.ndarray) -> np.ndarray:
    E, F, G = kinematics.ik_coefficients(DESC, x)
    return 2.0 * np.arctan2(G + F, -E + np.sqrt(E * E + F * F - G * G))


def test_stable_reference_ik_agrees_with_inverse_on_well_conditioned_poses():
    good = POSES[g_minus_f(POSES) > 1e-3]
    np.testing.assert_allclose(stable_ik(good), kinematics.inverse(DESC, good), atol=1e-12)


@pytest.mark.parametrize("dz", [0.0, 1e-12, 1e-10])
def test_ik_is_accurate_near_g_equal_f(dz):
    x = np.array([0.0, 0.0, Z_DEGENERATE + dz, 0.0])
    assert g_minus_f(x) < 1e-9
    q = kinematics.inverse(DESC, x)
    np.testing.assert_allclose(q, stable_ik(x), rtol=0, atol=1e-12)
    assert np.abs(kinematics.closure_residual(DESC, x, q)).max() < 1e-12


def test_ik_then_fk_theta_round_trip_on_all_1000_poses():
    q = kinematics.inverse(DESC, POSES)
    x, _ = kinematics.forward(DESC, q)
    assert np.abs(x - POSES)[:, 3].max() < 1e-9
    assert np.abs(kinematics.closure_residual(DESC, POSES, q)).max() < 1e-12
