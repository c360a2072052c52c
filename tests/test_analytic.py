"""The analytic eq (5) model and its backend: energy, M(q), C and G, statics, batching.

Every test runs on the default path (the numba kernel when available, else numpy); the
kernel-vs-numpy agreement is a test of its own, so ``DELTA4_NUMBA=0 pytest`` covers the rest.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from poses import reachable_poses

from delta4_env import description, kinematics
from delta4_env.backends import analytic as an
from delta4_env.backends import make_backend
from delta4_env.backends.base import ExternalForce, PlantConfig
from delta4_env.errors import PhysicsError

DESC = description.load()
HOME = np.asarray(DESC.home_pose, dtype=float)
Q_HOME = kinematics.inverse(DESC, HOME)
PATHS = [False, True]


def random_poses(n: int, seed: int) -> np.ndarray:
    """Reachable poses across the workspace with joint angles inside the limits."""
    return reachable_poses(DESC, n, seed)


POSES = random_poses(50, seed=1)
Q_POSES = kinematics.inverse(DESC, POSES)


# ---- (a) energy ------------------------------------------------------------------------------


def ballistic_start() -> tuple[np.ndarray, np.ndarray]:
    """Home pose thrown up, sideways and twisting: an arc that stays in the workspace 0.5 s."""
    x_dot = np.array([0.2, -0.1, 3.0, 2.0])
    return Q_HOME, kinematics.joint_velocities(DESC, HOME, x_dot, Q_HOME)


# (integrator, dt, tolerance on max |E(t) - E(0)| / kinetic energy at t = 0). Measured:
# euler 6.8e-5 at 1e-5 s (first order), ros2 9.3e-8 at 1e-4 s (second order); the numpy path
# (no numba) uses dt 10x larger to stay quick: euler 6.8e-4, ros2 9.4e-6.
ENERGY_CASES = [("euler", 1e-5, 3e-4), ("ros2", 1e-4, 3e-7)]


@pytest.mark.parametrize(("integrator", "dt", "tol"), ENERGY_CASES)
def test_energy_conserved_without_torque_or_friction(integrator: str, dt: float, tol: float):
    q0, dq0 = ballistic_start()
    batch = an.AnalyticBatch(PlantConfig(DESC), 1, dt, integrator=integrator)
    batch.reset(q0, dq0, HOME)
    kinetic0 = 0.5 * dq0 @ an.mass_matrix(DESC, q0, HOME) @ dq0
    e0 = float(an.energy(DESC, q0, dq0, HOME))
    zero = np.zeros((1, 4))
    worst, every = 0.0, max(1, round(1e-3 / dt))
    z_range = [HOME[2], HOME[2]]
    for k in range(round(0.5 / dt)):
        batch.step(zero)
        if k % every == 0:
            worst = max(worst, abs(float(an.energy(DESC, batch.q, batch.dq, batch.x)[0]) - e0))
            z_range = [min(z_range[0], batch.x[0, 2]), max(z_range[1], batch.x[0, 2])]
    assert z_range[1] - z_range[0] > 0.2  # it really flew: energy went kinetic <-> potential
    assert worst / kinetic0 < tol


def test_energy_error_order_of_the_integrators():
    """Halving dt divides the energy error by ~2 (Euler) and ~4 (ROS2)."""
    q0, dq0 = ballistic_start()
    e0 = float(an.energy(DESC, q0, dq0, HOME))

    def error(integrator: str, dt: float) -> float:
        batch = an.AnalyticBatch(PlantConfig(DESC), 1, dt, integrator=integrator)
        batch.reset(q0, dq0, HOME)
        for _ in range(round(0.2 / dt)):
            batch.step(np.zeros((1, 4)))
        return abs(float(an.energy(DESC, batch.q, batch.dq, batch.x)[0]) - e0)

    assert 1.6 < error("euler", 1e-3) / error("euler", 5e-4) < 2.5
    assert 3.2 < error("ros2", 1e-3) / error("ros2", 5e-4) < 4.8


# ---- (b) M(q) --------------------------------------------------------------------------------


def test_mass_matrix_symmetric_positive_definite():
    m = an.mass_matrix(DESC, Q_POSES, POSES)
    assert m.shape == (50, 4, 4)
    np.testing.assert_allclose(m, np.swapaxes(m, -1, -2), rtol=0, atol=1e-15)
    eig = np.linalg.eigvalsh(m)
    # J_x^T M_x J_x is positive semi-definite, so M >= I_arm
    assert np.all(eig >= an.lumped_model(DESC).arm_inertia * (1 - 1e-12))
    np.linalg.cholesky(m)  # raises if not positive definite


def test_mass_matrix_is_the_kinetic_energy():
    """1/2 dq^T M dq = arms + uniform rods + the two translating platform halves, each body's
    kinetic energy written from its own velocities (the kinematics), not from the lumped model:
    a uniform rod (mass m, radius r) with end velocities v_A, v_B has T = (m/6)(|v_A|^2 +
    v_A.v_B + |v_B|^2) + (m r^2 / 8) |v_B - v_A|^2 / L2^2 (its transverse spin)."""
    rng = np.random.default_rng(2)
    dq = rng.normal(0.0, 1.0, (50, 4))
    x_dot = np.einsum("nij,nj->ni", an.task_jacobian(DESC, Q_POSES, POSES), dq)
    np.testing.assert_allclose(
        kinematics.joint_velocities(DESC, POSES, x_dot, Q_POSES), dq, rtol=0, atol=1e-12
    )
    lev = 0.5 * DESC.theta_lever * np.asarray(DESC.half_sign)
    v_b = x_dot[:, None, :3] + (lev * x_dot[:, 3:4])[:, :, None] * np.array([0.0, 1.0, 0.0])
    L1, L2, m1, r1 = (
        DESC.upper_arm_length,
        DESC.lower_arm_length,
        DESC.upper_arm_mass,
        DESC.upper_arm_radius,
    )
    elbow_dir = -np.sin(Q_POSES)[..., None] * DESC.radial - np.cos(Q_POSES)[..., None] * [0, 0, 1]
    v_a = L1 * elbow_dir * dq[..., None]
    arm = 0.5 * (m1 * (L1**2 / 3 + r1**2 / 4) + DESC.rotor_inertia) * np.sum(dq**2, axis=1)
    m, r = DESC.rod_mass, DESC.rod_radius
    rod = (
        m / 6 * (np.sum(v_a**2, axis=2) + np.sum(v_a * v_b, axis=2) + np.sum(v_b**2, axis=2))
        + m * r**2 / 8 * np.sum((v_b - v_a) ** 2, axis=2) / L2**2
    )
    y = np.array([0.0, 1.0, 0.0])
    v_half = [x_dot[:, :3] + s * 0.5 * DESC.theta_lever * x_dot[:, 3:4] * y for s in (1, -1)]
    m_half = DESC.platform_half_mass + DESC.payload_mass / 2
    platform = 0.5 * m_half * sum(np.sum(v**2, axis=1) for v in v_half)
    kinetic = arm + 2 * np.sum(rod, axis=1) + platform
    m_q = an.mass_matrix(DESC, Q_POSES, POSES)
    np.testing.assert_allclose(0.5 * np.einsum("ni,nij,nj->n", dq, m_q, dq), kinetic, rtol=1e-12)
    # half of each rod's mass at each end (the old lumping) is measurably off: the rods matter
    lumped = arm + np.sum(m * (np.sum(v_a**2, axis=2) + np.sum(v_b**2, axis=2)), 1) + platform
    assert np.min(np.abs(lumped / kinetic - 1.0)) > 0.002


# ---- (c) C q_dot and G -----------------------------------------------------------------------


def test_bias_at_rest_is_gravity():
    np.testing.assert_allclose(
        an.bias_forces(DESC, Q_POSES, np.zeros((50, 4)), POSES),
        an.gravity_torque(DESC, Q_POSES, POSES),
        rtol=0,
        atol=1e-15,
    )


def test_forward_dynamics_inverts_inverse_dynamics():
    rng = np.random.default_rng(3)
    dq = rng.normal(0.0, 3.0, (50, 4))
    ddq = rng.normal(0.0, 50.0, (50, 4))
    tau = an.inverse_dynamics(DESC, Q_POSES, dq, ddq, POSES)
    np.testing.assert_allclose(
        an.forward_dynamics(DESC, Q_POSES, dq, tau, x=POSES), ddq, rtol=0, atol=1e-9
    )
    # and with the pose left to FK
    np.testing.assert_allclose(
        an.forward_dynamics(DESC, Q_POSES[:5], dq[:5], tau[:5]), ddq[:5], rtol=0, atol=1e-9
    )


def test_velocity_term_matches_lagrange():
    """C q_dot = dM/dt q_dot - 1/2 d(q_dot^T M q_dot)/dq, by central differences of M(q)."""
    rng = np.random.default_rng(4)
    eps = 1e-5
    for q, x in zip(Q_POSES[:10], POSES[:10], strict=True):
        dq = rng.normal(0.0, 2.0, 4)

        def mass(qq: np.ndarray, x_guess: np.ndarray = x) -> np.ndarray:
            return an.mass_matrix(DESC, qq, kinematics.forward(DESC, qq, x_guess)[0])

        m_dot = (mass(q + eps * dq) - mass(q - eps * dq)) / (2 * eps)
        grad = np.array(
            [dq @ (mass(q + eps * e) - mass(q - eps * e)) @ dq / (2 * eps) for e in np.eye(4)]
        )
        coriolis = m_dot @ dq - 0.5 * grad
        c_dq = an.bias_forces(DESC, q, dq, x) - an.gravity_torque(DESC, q, x)
        np.testing.assert_allclose(c_dq, coriolis, rtol=0, atol=1e-7 * (1 + np.abs(c_dq).max()))


def test_pose_bias_is_the_second_derivative_of_fk():
    """J_x_dot q_dot = d2 x / dt2 along q(t) = q + dq t, by central differences of FK."""
    rng = np.random.default_rng(5)
    eps = 1e-4
    for q, x in zip(Q_POSES[:10], POSES[:10], strict=True):
        dq = rng.normal(0.0, 2.0, 4)
        xp = kinematics.forward(DESC, q + eps * dq, x)[0]
        xm = kinematics.forward(DESC, q - eps * dq, x)[0]
        fd = (xp - 2 * x + xm) / eps**2
        jx = an.task_jacobian(DESC, q, x)
        np.testing.assert_allclose(an._pose_bias(DESC, x, q, dq, jx), fd, rtol=1e-5, atol=1e-5)


def test_gravity_is_the_gradient_of_the_potential():
    eps = 1e-6
    for q, x in zip(Q_POSES[:10], POSES[:10], strict=True):

        def potential(qq: np.ndarray, x_guess: np.ndarray = x) -> float:
            return float(an.energy(DESC, qq, np.zeros(4), kinematics.forward(DESC, qq, x_guess)[0]))

        grad = [(potential(q + eps * e) - potential(q - eps * e)) / (2 * eps) for e in np.eye(4)]
        np.testing.assert_allclose(an.gravity_torque(DESC, q, x), grad, atol=1e-8)


# ---- (d) statics -----------------------------------------------------------------------------


def test_holding_torque_at_home_by_hand():
    """At (0, 0, -0.5, 0) every arm carries a quarter of the platform weight.

    Arm i's loop lies in its radial-vertical plane: rho = R - r + L1 cos q (radial), zeta =
    Z + L1 sin q (vertical), rho^2 + zeta^2 = L2^2. Moving all joints together by dq moves the
    platform only in Z: dZ/dq = -L1 (cos q + sin q rho / |zeta|). Virtual work: tau_i =
    (W / 4) dZ/dq - (m_u / 2 + m_rod) g L1 cos q, with W the platform weight (rod halves in).
    Negative: with q > 0 downwards, holding means pushing up.
    """
    g, L1 = 9.81, DESC.upper_arm_length
    q = Q_HOME[0]
    rho = DESC.base_radius - DESC.platform_radius + L1 * math.cos(q)
    zeta = HOME[2] + L1 * math.sin(q)
    assert math.hypot(rho, zeta) == pytest.approx(DESC.lower_arm_length, abs=1e-12)
    dz_dq = -L1 * (math.cos(q) + math.sin(q) * rho / abs(zeta))
    weight = (2 * DESC.platform_half_mass + DESC.payload_mass + 4 * DESC.rod_mass) * g
    arm = (DESC.upper_arm_mass / 2 + DESC.rod_mass) * g * L1 * math.cos(q)
    expected = weight / 4 * dz_dq - arm
    tau = an.gravity_torque(DESC, Q_HOME, HOME)
    np.testing.assert_allclose(tau, np.full(4, expected), rtol=1e-12)
    # and J_x^T (0, 0, W, 0): the platform's share
    jx = an.task_jacobian(DESC, Q_HOME, HOME)
    np.testing.assert_allclose(jx.T @ [0, 0, weight, 0], np.full(4, weight / 4 * dz_dq))


@pytest.mark.parametrize("use_numba", PATHS)
def test_backend_holds_still_with_gravity_torque(use_numba: bool):
    for x in POSES[:5]:
        q = kinematics.inverse(DESC, x)
        b = an.AnalyticBatch(PlantConfig(DESC), 1, use_numba=use_numba)
        b.reset(q, 0.0, x)
        tau = an.gravity_torque(DESC, q, x)[None]
        for _ in range(200):
            b.step(tau)
        np.testing.assert_allclose(b.q[0], q, rtol=0, atol=1e-11)
        assert np.abs(b.dq).max() < 1e-9


@pytest.mark.parametrize("use_numba", PATHS)
def test_external_force_is_mapped_by_jx_transpose(use_numba: bool):
    """tau = G - J_x^T F holds the robot still against a platform force F."""
    force = np.array([3.0, -2.0, 5.0])
    x = POSES[7]
    q = kinematics.inverse(DESC, x)
    jx = an.task_jacobian(DESC, q, x)
    tau = an.gravity_torque(DESC, q, x) - jx[:3].T @ force
    b = an.AnalyticBatch(PlantConfig(DESC), 1, use_numba=use_numba)
    b.reset(q, 0.0, x)
    for _ in range(200):
        b.step(tau[None], force[None])
    np.testing.assert_allclose(b.q[0], q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(
        an.forward_dynamics(DESC, q, np.zeros(4), tau, x=x, f_ext=force), 0.0, atol=1e-10
    )


def test_backend_applies_the_plants_external_force_in_its_window():
    force = ExternalForce(force=(0.0, 0.0, -20.0), t_on=0.05, t_off=0.1)
    be = an.AnalyticBackend(PlantConfig(DESC, external_force=force))
    be.reset(Q_HOME, np.zeros(4), HOME)
    tau = an.gravity_torque(DESC, Q_HOME, HOME)
    for _ in range(50):  # t in [0, 0.05): off
        be.step(tau)
    np.testing.assert_allclose(be.joint_state()[0], Q_HOME, atol=1e-11)
    be.step(tau)  # t = 0.05: on, pushes the platform down, so q grows
    assert np.all(be.joint_state()[1] > 1e-3)


# ---- friction and ripple ---------------------------------------------------------------------

ROUGH = PlantConfig(
    DESC,
    coulomb=(0.2, 0.1, 0.15, 0.3),
    viscous=(0.02, 0.01, 0.0, 0.03),
    ripple_amplitude=(0.02, 0.0, 0.01, 0.03),
    ripple_periods=8,
    ripple_phase=(0.0, 1.0, 2.0, 3.0),
    external_force=ExternalForce(force=(1.0, 2.0, -3.0)),
)


def test_friction_mirrors_the_plant_slot():
    """The vectorized law (numpy path; the kernel is checked against it below) is the plant's
    friction_torque, ripple included, and its slope is d tau_f / d dq."""
    rng = np.random.default_rng(8)
    q, dq = rng.uniform(-1.0, 1.0, (20, 4)), rng.normal(0.0, 0.01, (20, 4))
    tau_f, slope = an.plant_friction(ROUGH, q, dq)
    for i in range(20):
        np.testing.assert_allclose(tau_f[i], ROUGH.friction_torque(q[i], dq[i]), rtol=1e-14)
    eps = 1e-7
    fd = (an.plant_friction(ROUGH, q, dq + eps)[0] - an.plant_friction(ROUGH, q, dq - eps)[0]) / (
        2 * eps
    )
    np.testing.assert_allclose(slope, fd, rtol=1e-5)


@pytest.mark.parametrize("integrator", ["euler", "ros2"])
def test_kernel_matches_the_numpy_path(integrator: str):
    """The compiled kernel and the kinematics-based numpy path (which calls the plant's
    friction_torque slot) integrate the same equations: friction, ripple and force included."""
    rng = np.random.default_rng(6)
    q0 = Q_POSES[:12]
    dq0 = rng.normal(0.0, 2.0, (12, 4))
    tau = an.gravity_torque(DESC, q0, POSES[:12]) + rng.normal(0.0, 0.2, (12, 4))
    f = rng.normal(0.0, 2.0, (12, 3))
    runs = []
    for use_numba in (True, False):
        b = an.AnalyticBatch(ROUGH, 12, 1e-3, 2, integrator=integrator, use_numba=use_numba)
        b.reset(q0, dq0, POSES[:12])
        for _ in range(150):
            b.step(tau, f)
        runs.append((b.q.copy(), b.dq.copy(), b.x.copy()))
    for fast, ref in zip(*runs, strict=True):
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-10)


def test_overridden_friction_law_is_used():
    class Sticky(PlantConfig):
        def friction_torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
            return 0.5 * np.ones_like(dq)  # a constant torque against q > 0

    b = an.AnalyticBatch(Sticky(DESC), 1)
    assert not b.use_numba
    b.reset(Q_HOME, 0.0, HOME)
    tau = an.gravity_torque(DESC, Q_HOME, HOME) + 0.5
    for _ in range(20):
        b.step(tau[None])
    np.testing.assert_allclose(b.q[0], Q_HOME, atol=1e-11)


@pytest.mark.parametrize("integrator", ["euler", "ros2"])
def test_stiff_coulomb_friction_is_stable_at_1ms(integrator: str):
    """coulomb / stribeck_velocity = 250 N m s/rad: explicit at 1 ms would diverge."""
    plant = PlantConfig(DESC, coulomb=(0.5,) * 4)
    b = an.AnalyticBatch(plant, 1, 1e-3, integrator=integrator)
    b.reset(Q_HOME, 0.0, HOME)
    tau = an.gravity_torque(DESC, Q_HOME, HOME) + 0.2  # below the Coulomb level: creeps
    for _ in range(500):
        b.step(tau[None])
    creep = plant.stribeck_velocity * math.atanh(0.2 / 0.5)  # where tanh friction balances
    assert np.abs(b.dq).max() < 2 * creep


def test_ros2_is_second_order_accurate():
    """Open-loop torques: halving dt divides the ROS2 error by ~4, and it beats Euler."""
    plant = PlantConfig(DESC, viscous=(0.01,) * 4)
    phase = np.arange(4) * np.pi / 2
    g0 = an.gravity_torque(DESC, Q_HOME, HOME)

    def run(integrator: str, substeps: int) -> np.ndarray:
        b = an.AnalyticBatch(plant, 1, 1e-3, substeps, integrator=integrator)
        b.reset(Q_HOME, 0.0, HOME)
        for k in range(300):
            b.step((g0 + 0.1 * np.sin(2 * np.pi * 3 * k * 1e-3 + phase))[None])
        return b.q[0].copy()

    ref = run("ros2", 64)
    e1, e2 = (np.abs(run("ros2", s) - ref).max() for s in (1, 2))
    assert 3.0 < e1 / e2 < 5.0
    assert np.abs(run("euler", 1) - ref).max() > 100 * e1


# ---- (e) batch == single robots --------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["euler", "ros2"])
@pytest.mark.parametrize("use_numba", PATHS)
def test_batch_equals_single_robots(use_numba: bool, integrator: str):
    n = 8
    rng = np.random.default_rng(7)
    q0, x0 = Q_POSES[:n], POSES[:n]
    dq0 = rng.normal(0.0, 1.0, (n, 4))
    taus = an.gravity_torque(DESC, q0, x0) + rng.normal(0.0, 0.1, (60, n, 4))
    batch = an.AnalyticBatch(ROUGH, n, integrator=integrator, use_numba=use_numba)
    batch.reset(q0, dq0, x0)
    force = np.broadcast_to(ROUGH.external_force.force, (n, 3))
    for tau in taus:
        batch.step(tau, force)
    for i in range(n):
        be = an.AnalyticBackend(ROUGH, integrator=integrator)
        be._batch.use_numba = use_numba
        be.reset(q0[i], dq0[i], x0[i])
        for tau in taus:
            be.step(tau[i])
        q, dq = be.joint_state()
        if use_numba:  # the same compiled loop body: bit for bit
            np.testing.assert_array_equal(q, batch.q[i])
            np.testing.assert_array_equal(dq, batch.dq[i])
            np.testing.assert_array_equal(be.platform_pose(), batch.x[i])
        else:
            np.testing.assert_allclose(q, batch.q[i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(dq, batch.dq[i], rtol=0, atol=1e-12)


@pytest.mark.parametrize("use_numba", PATHS)
def test_batch_partial_reset_and_non_strict_failure(use_numba: bool):
    b = an.AnalyticBatch(PlantConfig(DESC), 3, strict=False, use_numba=use_numba)
    tau = np.tile(an.gravity_torque(DESC, Q_HOME, HOME), (3, 1))
    tau[1, 2] = np.nan  # a broken command on robot 1 only
    for _ in range(10):
        b.step(tau)
    assert b.status.tolist() == [an.OK, an.NON_FINITE, an.OK]
    np.testing.assert_allclose(b.q[[0, 2]], [Q_HOME, Q_HOME], atol=1e-12)
    b.reset(Q_HOME, 0.0, HOME, indices=[1])
    assert np.all(b.status == an.OK)
    assert b.t == pytest.approx(0.01)  # a partial reset keeps the clock
    b.reset(Q_HOME)
    assert b.t == 0.0


def test_strict_backend_raises_physics_error():
    be = an.AnalyticBackend(PlantConfig(DESC))
    be.reset(Q_HOME, np.zeros(4), HOME)
    be.step(an.gravity_torque(DESC, Q_HOME, HOME))
    with pytest.raises(ValueError, match="torque command must be finite"):
        be.step(np.array([0.0, np.inf, 0.0, 0.0]))  # refused before stepping (the contract)
    with pytest.raises(ValueError, match="out of any physical range"):
        be.step(np.array([0.0, 1e150, 0.0, 0.0]))  # refused before stepping (the contract)
    with pytest.raises(PhysicsError, match="robot 0 of 1: forward kinematics"):
        be.step(np.array([0.0, 5e5, 0.0, 0.0]))  # accepted, but the loops cannot follow


# ---- the Backend slot ------------------------------------------------------------------------


def test_backend_interface():
    be = make_backend("analytic", PlantConfig(DESC), 1e-3, 2)
    assert isinstance(be, an.AnalyticBackend)
    assert be.name == "analytic" and be.simulated
    be.reset(Q_HOME, np.zeros(4), HOME + np.array([1e-4, 0, 0, 0]))  # a pose guess is refined by FK
    np.testing.assert_allclose(be.platform_pose(), HOME, atol=1e-12)
    q, _ = be.joint_state()
    q[:] = 0.0  # fresh arrays
    assert np.all(be.joint_state()[0] == Q_HOME)
    assert be.closure_error() == 0.0
    be.step(an.gravity_torque(DESC, Q_HOME, HOME))
    assert be.time == pytest.approx(1e-3)
    frame = be.render(64, 48, None)  # drawn by a PyBullet model of the same plant
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    be.close()
    be.close()
    with pytest.raises(ValueError, match="shape"):
        be.reset(Q_HOME[:3], np.zeros(4), HOME)
    with pytest.raises(ValueError, match="integrator"):
        an.AnalyticBackend(PlantConfig(DESC), integrator="rk4")
    with pytest.raises(ValueError, match="control_dt"):
        an.AnalyticBackend(PlantConfig(DESC), control_dt=0.0)
    be.close()
    be.close()


def test_plant_description_is_the_truth():
    """The backend simulates plant.description (model errors), not the shipped one."""
    heavy = DESC.with_changes(payload_mass=0.4)
    be = an.AnalyticBackend(PlantConfig(heavy))
    be.reset(Q_HOME, np.zeros(4), HOME)
    for _ in range(20):
        be.step(an.gravity_torque(DESC, Q_HOME, HOME))  # nominal gravity comp: too weak
    assert np.all(be.joint_state()[1] > 0.0)  # the heavier platform sinks


def test_benchmark_helpers_run():
    rate = an.batched_steps_per_second(8, steps=8)
    assert rate > 0.0
    assert an.benchmark(4, steps=8)["single_step_us"] > 0.0


def test_the_episode_seed_reaches_the_analytic_plant():
    """Regression: the analytic backend read its plant once, at construction, so the per-seed
    ripple phases of paper-rig never reached it and every seed gave the same episode (main at
    390766d: `delta4 evaluate --controller ssmc --backend analytic --seed 0` and `--seed 1`
    were bit-identical). Uses only the env's public API, so it runs on that commit too."""
    import baselines
    from delta4_env.env import Delta4TrackEnv
    from delta4_env.evaluation import run_episode

    env = Delta4TrackEnv(backend="analytic", duration=0.3, disturbance="paper-rig")
    try:
        runs = [
            run_episode(env, baselines.make("ssmc", dt=env.dt), seed=s).tracking_rmse_deg
            for s in (0, 1)
        ]
    finally:
        env.close()
    assert runs[0] != runs[1]
