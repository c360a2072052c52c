"""The closed-chain PyBullet model: one test per pitfall of the paper notes that would catch its
return ("Closed chains in PyBullet: pitfalls"), and the loop-closure error on the paper circle.

(a) default joint motors disabled, (b) no contacts, (c) inertia from the URDF, (d) constraint
pivots relative to the centre of mass, (e) a start state satisfying the IK, (f) constraint
maxForce, (g) the URDF-by-path cache, (h) the closure measurement, (i) many models in one
process, (j) closure error over the paper circle at 1x and 5x speed, (k) no hidden losses
(Bullet's default link damping), (l) no joint stops (the same as every backend: none).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet
import pytest

from delta4_env import description, disturbances, kinematics, trajectories
from delta4_env.backends import analytic, make_backend
from delta4_env.backends.pybullet.backend import CONSTRAINT_MAX_FORCE, PyBulletBackend
from delta4_env.backends.pybullet.urdf import ROD_SIDES
from delta4_env.env import Delta4TrackEnv
from delta4_env.errors import BackendError

DESC = description.load()
PLANT = disturbances.make_plant(DESC, disturbances.Disturbances())
HOME = np.asarray(DESC.home_pose, dtype=float)
Q_HOME = kinematics.inverse(DESC, HOME)
POSES = np.array(
    [
        HOME,
        [0.10, 0.0, -0.50, 0.0],
        [-0.06, 0.08, -0.45, 0.4],
        [0.05, -0.09, -0.56, -0.6],
        [0.0, 0.0, -0.52, 1.2],
    ]
)


@pytest.fixture
def backend():
    be = PyBulletBackend(PLANT)
    yield be
    be.close()


def quat_matrix(quat) -> np.ndarray:
    return np.asarray(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)


def pd_action(obs: np.ndarray) -> np.ndarray:
    """Joint PD of the brief: Kp = 40, Kd = 0.2 on deg, volts to the normalized action."""
    e = obs[20:24].astype(np.float64)
    e_dot = obs[12:16].astype(np.float64) - obs[4:8]
    return np.clip(np.degrees(40.0 * e + 0.2 * e_dot) / 8.0 * (1.3 / 3.8), -1.0, 1.0)


def hold(be: PyBulletBackend, q0: np.ndarray, steps: int) -> None:
    """Gravity feed-forward at q0 (analytic eq 5 G) plus a stiff joint PD about q0."""
    g0 = analytic.gravity_torque(DESC, q0)
    for _ in range(steps):
        q, dq = be.joint_state()
        be.step(g0 + 30.0 * (q0 - q) - 1.0 * dq)


# ---- (a) default motors disabled --------------------------------------------------------------


def test_a_robot_held_under_gravity_stays_put_for_2000_steps(backend):
    backend.reset(Q_HOME, np.zeros(4), HOME)
    worst = 0.0
    for _ in range(20):
        hold(backend, Q_HOME, 100)
        worst = max(worst, backend.closure_error())
    q, dq = backend.joint_state()
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
    assert np.abs(q - Q_HOME).max() < 1e-4, f"drift {np.abs(q - Q_HOME).max():.3g} rad"
    assert np.abs(dq).max() < 1e-3
    assert worst < 1e-5, f"closure error {worst * 1e3:.4f} mm"
    pose = backend.platform_pose()
    np.testing.assert_allclose(pose[:3], HOME[:3], atol=1e-5)
    # theta = s / 0.02 m from the bodies' slide: a 1 um residual there is 5e-5 rad (measured
    # 2.1e-5 rad, the loops' static residual; the arms hold to 5e-8 rad)
    assert abs(pose[3] - HOME[3]) < 1e-4


def test_a_spherical_joint_motors_apply_no_torque(backend):
    backend.reset(Q_HOME, np.zeros(4), HOME)
    hold(backend, Q_HOME, 50)
    bc = backend._client
    for rod in backend.rod_ids:
        applied = bc.getJointStateMultiDof(backend.robot, rod)[3]
        assert applied == (0.0, 0.0, 0.0), f"rod joint {rod} motor applies {applied}"


def test_a_with_zero_torque_the_arms_fall_freely(backend):
    """Zero torque under gravity: the arms fall as the analytic eq (5) model predicts (the rods'
    and arms' default motors would hold them up)."""
    model = make_backend("analytic", PLANT)
    for be in (backend, model):
        be.reset(Q_HOME, np.zeros(4), HOME)
        for _ in range(100):
            be.step(np.zeros(4))
    q_pb, dq_pb = backend.joint_state()
    q_an, dq_an = model.joint_state()
    fall_pb, fall_an = q_pb - Q_HOME, q_an - Q_HOME
    assert np.all(fall_pb > 0.1)  # q > 0 is down: 0.17 rad in 0.1 s
    np.testing.assert_allclose(fall_pb, fall_an, rtol=0.03)  # measured: 1.1 % (rod inertia)
    np.testing.assert_allclose(dq_pb, dq_an, rtol=0.03)
    assert backend.closure_error() < 1e-4


def test_a_the_platform_slide_is_free(backend):
    """A pure theta wrench moves theta as the analytic model predicts (the slide's default
    velocity motor would hold it)."""
    tau_theta = np.linalg.solve(
        kinematics.jacobian(DESC, HOME, Q_HOME).T, np.array([0.0, 0.0, 0.0, 1e-3])
    )
    model = make_backend("analytic", PLANT)
    for be in (backend, model):
        be.reset(Q_HOME, np.zeros(4), HOME)
        for _ in range(100):
            q, _ = be.joint_state()
            be.step(analytic.gravity_torque(DESC, q) + tau_theta)
    theta_pb = backend.platform_pose()[3]
    theta_an = model.platform_pose()[3]
    assert theta_an > 0.05
    assert theta_pb == pytest.approx(theta_an, rel=0.2)  # measured: 10 % (rod inertia)


# ---- (b) no contacts ------------------------------------------------------------------------


def test_b_no_contacts_after_stepping(backend):
    backend.reset(Q_HOME, np.zeros(4), HOME)
    for k in range(300):
        backend.step(np.full(4, 0.5 * math.sin(0.02 * k)) + analytic.gravity_torque(DESC, Q_HOME))
        if k % 50 == 0:
            assert backend.contact_count() == 0
    assert backend.contact_count() == 0
    bc = backend._client
    assert bc.getContactPoints(backend.robot, backend.platform) == ()
    # and nothing to collide with: no link carries a collision shape
    for body in (backend.robot, backend.platform):
        for link in range(-1, bc.getNumJoints(body)):
            assert bc.getCollisionShapeData(body, link) == ()


# ---- (c) inertia from the file ---------------------------------------------------------------


def test_c_link_inertias_come_from_the_urdf(backend):
    bc = backend._client
    m1, r1, L1 = DESC.upper_arm_mass, DESC.upper_arm_radius, DESC.upper_arm_length
    i_axis = m1 * r1**2 / 2
    i_perp = m1 * L1**2 / 12 + m1 * r1**2 / 4 + DESC.rotor_inertia
    for joint in backend.motor_ids:
        info = bc.getDynamicsInfo(backend.robot, joint)
        assert info[0] == pytest.approx(m1)
        np.testing.assert_allclose(info[2], [i_axis, i_perp, i_perp], rtol=1e-6)
        assert min(info[2]) > 1e-5  # not PyBullet's ~3e-8 fallback
        np.testing.assert_allclose(info[3], [L1 / 2, 0, 0], atol=1e-12)  # COM mid-arm
    mr, rr, L2 = DESC.rod_mass, DESC.rod_radius, DESC.lower_arm_length
    rod_perp = mr * L2**2 / 12 + mr * rr**2 / 4
    for rod in backend.rod_ids:
        info = bc.getDynamicsInfo(backend.robot, rod)
        assert info[0] == pytest.approx(mr)
        np.testing.assert_allclose(info[2], [mr * rr**2 / 2, rod_perp, rod_perp], rtol=1e-6)
        np.testing.assert_allclose(info[3], [L2 / 2, 0, 0], atol=1e-12)
    for link in (-1, 0):
        info = bc.getDynamicsInfo(backend.platform, link)
        assert info[0] == pytest.approx(DESC.platform_half_mass)
        np.testing.assert_allclose(info[2], [DESC.platform_half_inertia] * 3, rtol=1e-6)


# ---- (d) constraint pivots relative to each link's centre of mass -----------------------------


def test_d_constraint_pivots_are_the_rod_ends_and_platform_points(backend):
    """Each point-to-point pivot, mapped through its link's COM frame, lands on the geometric rod
    end / platform attachment point (a URDF-frame pivot would be L2/2 off)."""
    pose = POSES[2]
    q = kinematics.inverse(DESC, pose)
    backend.reset(q, np.zeros(4), pose)
    bc = backend._client
    platform_points = kinematics.platform_points(DESC, pose)
    half_b_pos, half_b_orn = bc.getLinkState(backend.platform, 0, computeForwardKinematics=1)[:2]
    half_a_pos, half_a_orn = bc.getBasePositionAndOrientation(backend.platform)
    for k, cid in enumerate(backend.constraint_ids):
        info = bc.getConstraintInfo(cid)
        parent_link, child_link, pivot_parent, pivot_child = info[1], info[3], info[6], info[7]
        assert parent_link == backend.rod_ids[k]
        link_state = bc.getLinkState(backend.robot, parent_link, computeForwardKinematics=1)
        com_pos, com_orn = link_state[:2]
        rod_end = np.asarray(com_pos) + quat_matrix(com_orn) @ np.asarray(pivot_parent)
        if child_link == -1:
            pos, orn = half_a_pos, half_a_orn
        else:
            pos, orn = half_b_pos, half_b_orn
        plat = np.asarray(pos) + quat_matrix(orn) @ np.asarray(pivot_child)
        i, side = divmod(k, 2)
        target = platform_points[i] + ROD_SIDES[side] * DESC.rod_spacing / 2 * DESC.tangent[i]
        np.testing.assert_allclose(rod_end, target, atol=1e-9)
        np.testing.assert_allclose(plat, target, atol=1e-9)


def test_d_loops_stay_closed_at_the_geometric_points_while_held(backend):
    """With COM-relative pivots the solver closes the loops where the geometry has them."""
    pose = POSES[3]
    q = kinematics.inverse(DESC, pose)
    backend.reset(q, np.zeros(4), pose)
    assert backend.closure_error_from_links() < 1e-6
    hold(backend, q, 200)
    assert backend.closure_error_from_links() < 1e-5


# ---- (e) the start state satisfies the IK -----------------------------------------------------


@pytest.mark.parametrize("pose", POSES, ids=[f"pose{k}" for k in range(len(POSES))])
def test_e_closure_error_right_after_reset(backend, pose):
    q = kinematics.inverse(DESC, pose)
    backend.reset(q, np.zeros(4), pose)
    assert backend.closure_error() < 1e-6
    assert backend.closure_error_from_links() < 1e-6
    np.testing.assert_allclose(backend.platform_pose(), pose, atol=1e-9)
    q_read, dq_read = backend.joint_state()
    np.testing.assert_allclose(q_read, q, atol=1e-12)
    np.testing.assert_array_equal(dq_read, 0.0)
    assert backend.time == 0.0


def test_e_moving_start_state_stays_closed(backend):
    """A start with velocities (rods and slide moving consistently) keeps the loops closed."""
    pose = POSES[2]
    x_dot = np.array([0.3, -0.2, 0.1, 2.0])
    q = kinematics.inverse(DESC, pose)
    dq = kinematics.joint_velocities(DESC, pose, x_dot, q)
    backend.reset(q, dq, pose)
    assert backend.closure_error_from_links() < 1e-6
    np.testing.assert_allclose(backend.joint_state()[1], dq, atol=1e-12)
    pose_0 = backend.platform_pose()
    g0 = analytic.gravity_torque(DESC, q)
    worst = 0.0
    for _ in range(10):
        backend.step(g0)
        worst = max(worst, backend.closure_error_from_links())
    # measured 4.0 um (the same as from rest: solver settling); rods left still: 11 um
    assert worst < 6e-6, f"closure error {worst * 1e6:.2f} um"
    # the platform really moved with x_dot (pose from the bodies; rods left still: half of it)
    moved = (backend.platform_pose() - pose_0) / backend.time
    np.testing.assert_allclose(moved, x_dot, rtol=0.05, atol=0.01)


# ---- (f) constraint maxForce -------------------------------------------------------------------


def _hard_shake(backend, steps: int = 150) -> float:
    """Largest loop gap (m) under the peak torque (+-3.8 N*m) alternating at 20 Hz from home."""
    backend.reset(Q_HOME, np.zeros(4), HOME)
    worst = 0.0
    for k in range(steps):
        sign = 1.0 if (k // 25) % 2 == 0 else -1.0
        swing = sign * DESC.peak_torque * np.array([1, -1, 1, -1])
        backend.step(analytic.gravity_torque(DESC, Q_HOME) + swing)
        worst = max(worst, backend.closure_error_from_links())
    return worst


def test_f_constraint_max_force_keeps_the_loops_closed(backend):
    """The pitfall: a low constraint maxForce lets the loops open silently under load. Measured:
    under the peak-torque shake the shipped cap keeps the gap at 0.034 mm; a 5 N cap lets it
    open to 0.93 mm (2 N: 23 mm)."""
    bc = backend._client
    assert len(backend.constraint_ids) == 8
    for cid in backend.constraint_ids:
        info = bc.getConstraintInfo(cid)
        assert info[4] == pybullet.JOINT_POINT2POINT
        assert info[10] == CONSTRAINT_MAX_FORCE
    shipped = _hard_shake(backend)
    for cid in backend.constraint_ids:
        bc.changeConstraint(cid, maxForce=5.0)
    capped = _hard_shake(backend)
    assert shipped < 5e-5, f"shipped cap: gap {shipped * 1e3:.4f} mm"
    assert capped > 5e-4, f"5 N cap: gap {capped * 1e3:.4f} mm"


# ---- (g) the URDF cache --------------------------------------------------------------------------


def test_g_two_descriptions_in_one_process_give_two_models():
    longer = DESC.with_changes(upper_arm_length=DESC.upper_arm_length + 0.01)
    backends = [
        PyBulletBackend(disturbances.make_plant(d, disturbances.Disturbances()))
        for d in (DESC, longer, DESC)
    ]
    try:
        elbows = []
        for be, desc in zip(backends, (DESC, longer, DESC), strict=True):
            q = kinematics.inverse(desc, HOME)
            be.reset(q, np.zeros(4), HOME)
            bc = be._client
            frames = np.array(
                [s[4] for s in bc.getLinkStates(be.robot, be.rod_ids, computeForwardKinematics=1)]
            )
            measured = 0.5 * (frames[0::2] + frames[1::2])  # the two rod joints straddle A_i
            expected = kinematics.elbow_points(desc, q)
            # link frames come back in single precision (~4e-8 m): 1e-6 against a 1 cm change
            np.testing.assert_allclose(measured, expected, atol=1e-6)
            np.testing.assert_allclose(
                np.linalg.norm(measured - desc.base_points, axis=1),
                desc.upper_arm_length,
                atol=1e-6,
            )
            assert be.closure_error_from_links() < 1e-6
            elbows.append(measured)
        assert np.abs(elbows[1] - elbows[0]).max() > 5e-3  # the models do differ
        np.testing.assert_allclose(elbows[2], elbows[0], atol=1e-9)
    finally:
        for be in backends:
            be.close()


def test_g_reloading_in_one_client_gets_the_new_description(backend):
    """PyBullet caches a URDF by path within a client: the backend writes a fresh path per load,
    so loading a changed description into the same client gives the changed model."""
    bc = backend._client

    def rod_joint_origins(body: int) -> np.ndarray:
        # parent frame of each rod ball joint, relative to the upper arm's COM (L1 / 2 ahead)
        return np.array([bc.getJointInfo(body, j)[14] for j in backend.rod_ids])

    first = rod_joint_origins(backend.robot)
    np.testing.assert_allclose(first[:, 0], DESC.upper_arm_length / 2, atol=1e-12)
    longer = DESC.with_changes(upper_arm_length=DESC.upper_arm_length + 0.01)
    pose = np.array([0.0, 0.0, -0.5, 0.0])
    plant = dataclasses.replace(backend.plant, description=longer)
    backend.reset(kinematics.inverse(longer, pose), np.zeros(4), pose, plant=plant)
    second = rod_joint_origins(backend.robot)  # the same client, the new model
    np.testing.assert_allclose(second[:, 0], longer.upper_arm_length / 2, atol=1e-12)
    assert backend.closure_error() < 1e-9


# ---- (h) the closure measurement ---------------------------------------------------------------


def test_h_fast_closure_error_agrees_with_recomputed_link_frames():
    env = Delta4TrackEnv(
        trajectory=trajectories.circle(period=2.0), duration=0.3, disturbance="none"
    )
    try:
        obs, _ = env.reset(seed=0)
        be = env.unwrapped.backend
        worst_diff = worst = 0.0
        for _ in range(300):
            obs, _, terminated, truncated, info = env.step(pd_action(obs))
            fast, slow = be.closure_error(), be.closure_error_from_links()
            assert info["closure_error_m"] == fast
            worst_diff = max(worst_diff, abs(fast - slow))
            worst = max(worst, slow)
            assert not terminated
        assert truncated
        print(f"closure fast vs links: max |diff| {worst_diff:.3g} m, max gap {worst:.3g} m")
        assert worst_diff < 1e-7
        assert worst > 1e-7  # it is moving: the gap is not trivially zero
        assert float(np.abs(obs[4:8]).max()) > 0.5  # rad/s
    finally:
        env.close()


def test_h_closure_error_sees_an_opened_loop(backend):
    """Both measurements report a loop pulled open by a weak constraint."""
    backend.reset(Q_HOME, np.zeros(4), HOME)
    bc = backend._client
    for cid in backend.constraint_ids:
        bc.changeConstraint(cid, maxForce=1e-3)
    for _ in range(50):
        backend.step(np.array([3.8, -3.8, 3.8, -3.8]))
    fast, slow = backend.closure_error(), backend.closure_error_from_links()
    assert slow > 1e-3
    assert fast == pytest.approx(slow, abs=1e-7)


# ---- (i) many models in one process ------------------------------------------------------------


def run_env(env: Delta4TrackEnv, gain: float, steps: int):
    obs, _ = env.reset(seed=3)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(np.clip(gain * pd_action(obs) + 0.05 * gain, -1, 1))
        out.append(obs)
    return out


def test_i_envs_stepped_alternately_match_each_run_alone():
    steps = 200

    def make(traj):
        return Delta4TrackEnv(trajectory=traj, duration=0.25)  # default paper-rig disturbances

    alone_a = make("circle")
    ref_a = run_env(alone_a, 1.0, steps)
    alone_a.close()
    alone_b = make("figure8")
    ref_b = run_env(alone_b, 0.5, steps)
    alone_b.close()

    env_a = make("circle")
    obs_a, _ = env_a.reset(seed=3)
    got_a = [obs_a]
    for _ in range(50):  # A runs alone for a while, then B is built next to it
        obs_a, *_ = env_a.step(np.clip(pd_action(obs_a) + 0.05, -1, 1))
        got_a.append(obs_a)
    env_b = make("figure8")
    obs_b, _ = env_b.reset(seed=3)
    got_b = [obs_b]
    for k in range(steps):
        if k < steps - 50:
            obs_a, *_ = env_a.step(np.clip(pd_action(obs_a) + 0.05, -1, 1))
            got_a.append(obs_a)
        obs_b, *_ = env_b.step(np.clip(0.5 * pd_action(obs_b) + 0.025, -1, 1))
        got_b.append(obs_b)
    env_a.close()
    env_b.close()
    assert len(got_a) == len(ref_a) and len(got_b) == len(ref_b)
    np.testing.assert_array_equal(np.array(got_a), np.array(ref_a))
    np.testing.assert_array_equal(np.array(got_b), np.array(ref_b))
    assert not np.array_equal(np.array(got_a), np.array(got_b))


def test_i_closing_one_backend_leaves_the_other_running():
    a, b = PyBulletBackend(PLANT), PyBulletBackend(PLANT)
    try:
        a.reset(Q_HOME, np.zeros(4), HOME)
        b.reset(Q_HOME, np.zeros(4), HOME)
        b.close()
        b.close()  # twice: a no-op
        with pytest.raises(BackendError):
            b.step(np.zeros(4))
        hold(a, Q_HOME, 20)
        assert a.closure_error() < 1e-5
        assert np.abs(a.joint_state()[0] - Q_HOME).max() < 1e-4
    finally:
        a.close()


# ---- (j) loop closure over the paper circle ----------------------------------------------------


def circle_closure(trajectory, duration: float) -> tuple[float, float, int]:
    env = Delta4TrackEnv(trajectory=trajectory, duration=duration, disturbance="none")
    try:
        obs, info = env.reset(seed=0)
        worst = info["closure_error_m"]
        worst_e = 0.0
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(pd_action(obs))
            steps += 1
            worst = max(worst, info["closure_error_m"])
            worst_e = max(worst_e, float(np.abs(info["tracking_error"]).max()))
            assert not terminated, info.get("termination_reason")
            if truncated:
                return worst, worst_e, steps
    finally:
        env.close()


def test_j_closure_error_over_the_paper_circle():
    worst, worst_e, steps = circle_closure("circle", 10.0)
    print(
        f"\npaper circle 10 s: max closure error {worst * 1e3:.5f} mm, "
        f"max tracking error {math.degrees(worst_e):.3f} deg over {steps} steps"
    )
    assert steps == 10000
    assert worst < 0.05e-3
    assert math.degrees(worst_e) < 1.0  # the PD tracks: the test really follows the circle


def test_j_closure_error_over_the_circle_5x_faster():
    worst, worst_e, steps = circle_closure(trajectories.circle(period=2.0), 2.0)
    print(
        f"\ncircle 5x (2 s): max closure error {worst * 1e3:.5f} mm, "
        f"max tracking error {math.degrees(worst_e):.3f} deg over {steps} steps"
    )
    assert steps == 2000
    assert worst < 0.5e-3
    assert math.degrees(worst_e) < 2.0


# ---- (k) no hidden losses: Bullet's default link damping (0.04) is off -------------------------


def test_k_energy_reads_the_analytic_kinetic_energy(backend):
    """energy() (from PyBullet's own link states) of a moving start, less that of the same pose
    at rest, is the exact-rod model's 1/2 dq^T M dq: the measurement the next test relies on."""
    pose = POSES[2]
    q = kinematics.inverse(DESC, pose)
    dq = kinematics.joint_velocities(DESC, pose, np.array([0.3, -0.2, 0.4, 1.5]), q)
    backend.reset(q, np.zeros(4), pose)
    rest = backend.energy()
    backend.reset(q, dq, pose)
    kinetic = 0.5 * dq @ analytic.mass_matrix(DESC, q, pose) @ dq
    assert kinetic > 0.01  # J: a real motion
    assert backend.energy() - rest == pytest.approx(kinetic, rel=1e-6)


def test_k_passive_fall_loses_only_the_integrators_energy(backend):
    """0.2 s of free fall from home at zero torque: semi-implicit Euler at 1 ms loses ~10 mJ of
    ~1.1 J (measured 10.4 mJ, MuJoCo's Euler 10.4 mJ); Bullet's default damping 0.04 lost 34 mJ."""
    backend.reset(Q_HOME, np.zeros(4), HOME)
    e0 = backend.energy()
    for _ in range(200):
        backend.step(np.zeros(4))
    _, dq = backend.joint_state()
    kinetic = 0.5 * dq @ analytic.mass_matrix(DESC, backend.joint_state()[0]) @ dq
    loss = e0 - backend.energy()
    print(f"\npassive fall 0.2 s: kinetic {kinetic:.3f} J, energy lost {loss * 1e3:.2f} mJ")
    assert kinetic > 0.5
    assert 0.0 < loss < 0.015


# ---- (l) no joint stops ------------------------------------------------------------------------


def test_l_no_joint_or_slide_stops(backend):
    """The arms are continuous joints and the slide has no limit (Bullet: lower > upper), so a
    free fall goes past the old 85 deg stop exactly as the analytic model (which has none)."""
    bc = backend._client
    for body, joints in ((backend.robot, backend.motor_ids), (backend.platform, [0])):
        for j in joints:
            lower, upper = bc.getJointInfo(body, j)[8:10]
            assert lower > upper, f"joint {j} of body {body} has a stop at {lower}..{upper}"
    model = make_backend("analytic", PLANT)
    for be in (backend, model):
        be.reset(Q_HOME, np.zeros(4), HOME)
        for _ in range(300):
            be.step(np.zeros(4))
    q_pb, q_an = backend.joint_state()[0], model.joint_state()[0]
    assert np.all(np.degrees(q_pb) > 100.0)  # measured 115.2 deg at 0.3 s
    np.testing.assert_allclose(np.degrees(q_pb), np.degrees(q_an), atol=0.2)  # measured 0.05
