"""The analytic eq (5) model against the closed-chain PyBullet model.

Statics must agree closely: the lumped rod masses (half at each end) have the rods' exact
centre of mass, so gravity is modelled exactly. Dynamics differ by the lumped model's known
simplification: two end point masses give a rod the rotational inertia m L2^2 / 4 instead of a
slender rod's m L2^2 / 12 (measured: 7-8 % of the excursion with the shipped rods; an
exact-rod prototype halved that, and with 10x lighter rods the gap falls to 1.1-1.4 %).
"""

from __future__ import annotations

import numpy as np
import pytest
from poses import reachable_poses

from delta4_env import description, kinematics
from delta4_env.backends import analytic as an
from delta4_env.backends.base import PlantConfig

pybullet_backend = pytest.importorskip("delta4_env.backends.pybullet_backend")

DESC = description.load()
DT = 1e-3


def workspace_poses(n: int, seed: int) -> np.ndarray:
    """The home pose and reachable poses across the workspace, joints inside their limits."""
    return reachable_poses(
        DESC, n, seed, (-0.15, -0.15, -0.62, -0.6), (0.15, 0.15, -0.42, 0.6), include_home=True
    )


def pybullet_holding_torque(pb, q: np.ndarray, x: np.ndarray, g_ff: np.ndarray) -> np.ndarray:
    """Steady torque that holds PyBullet at q: stiff joint PD plus gravity feed-forward.

    At rest the applied torque is PyBullet's own G (whatever the feed-forward); the PD only
    closes the gap, and q_ss - q = (G_pb - g_ff) / Kp stays below 1e-5 rad.
    """
    kp, kd = 300.0, 3.0  # N m/rad, N m s/rad: settles in ~0.1 s
    pb.reset(q, np.zeros(4), x)
    taus = []
    for _ in range(400):
        qq, dq = pb.joint_state()
        tau = g_ff + kp * (q - qq) - kd * dq
        pb.step(tau)
        taus.append(tau)
    qq, dq = pb.joint_state()
    assert np.abs(dq).max() < 1e-4 and np.abs(qq - q).max() < 1e-4  # really at rest there
    return np.mean(taus[-50:], axis=0)


def test_static_holding_torques_agree_within_2_percent():
    poses = workspace_poses(20, seed=11)
    pb = pybullet_backend.PyBulletBackend(PlantConfig(DESC), DT, 1)
    try:
        worst = 0.0
        for x in poses:
            q = kinematics.inverse(DESC, x)
            g = an.gravity_torque(DESC, q, x)
            held = pybullet_holding_torque(pb, q, x, g)
            worst = max(worst, float(np.abs(held - g).max() / np.abs(g).max()))
    finally:
        pb.close()
    print(f"static holding torques: worst relative difference {worst:.2e} over the poses")
    assert worst < 0.02  # measured: 1.5e-4 at worst


def open_loop(backend, x0: np.ndarray, desc) -> tuple[np.ndarray, np.ndarray]:
    """Joint response to gravity compensation at the start pose plus a small sinusoid, 0.5 s."""
    q0 = kinematics.inverse(desc, x0)
    g0 = an.gravity_torque(desc, q0, x0)
    t = np.arange(500) * DT
    taus = g0 + 0.05 * np.sin(2 * np.pi * 2.0 * t[:, None] + np.arange(4) * np.pi / 2)
    backend.reset(q0, np.zeros(4), x0)
    out = np.empty((len(t), 4))
    for k, tau in enumerate(taus):
        backend.step(tau)
        out[k] = backend.joint_state()[0]
    return q0, out


OPEN_LOOP_POSES = [
    np.asarray(DESC.home_pose, dtype=float),
    np.array([0.05, -0.08, -0.55, 0.3]),
    np.array([-0.1, 0.1, -0.45, -0.2]),
]


@pytest.mark.parametrize(
    ("rod_scale", "solver_iterations", "pb_substeps", "tol"),
    [
        (1.0, 50, 1, 0.12),  # shipped rods, default PyBullet settings: measured 7-8 %
        (0.1, 200, 2, 0.03),  # rods 10x lighter, a converged solver: measured 1.1-1.4 %
    ],
    ids=["shipped-rods", "light-rods"],
)
def test_open_loop_responses_agree(
    rod_scale: float, solver_iterations: int, pb_substeps: int, tol: float
):
    """max |q_pybullet - q_analytic| over 0.5 s, relative to the largest excursion from q0."""
    desc = DESC.with_changes(rod_mass=DESC.rod_mass * rod_scale)
    plant = PlantConfig(desc)
    pb = pybullet_backend.PyBulletBackend(
        plant, DT, pb_substeps, solver_iterations=solver_iterations
    )
    try:
        for x0 in OPEN_LOOP_POSES:
            # the analytic side as exact as it gets (ROS2, 4 substeps): the gap is the model's
            q0, q_an = open_loop(an.AnalyticBackend(plant, DT, 4, integrator="ros2"), x0, desc)
            _, q_pb = open_loop(pb, x0, desc)
            excursion = np.abs(q_an - q0).max()
            assert excursion > np.radians(1.0)  # a real motion, not a static check
            gap = np.abs(q_pb - q_an).max() / excursion
            print(f"open loop (rod x{rod_scale:g}): gap {gap:.3f} of the excursion, tol {tol}")
            assert gap < tol
            assert pb.closure_error() < 1e-4
    finally:
        pb.close()


def test_ssmc_tracking_on_the_circle_agrees_within_15_percent():
    """SSMC on the full paper circle, disturbances off: PyBullet vs the analytic model."""
    import baselines
    from delta4_env.env import Delta4TrackEnv
    from delta4_env.evaluation import run_episode

    rmse = {}
    for backend in ("pybullet", "analytic"):
        env = Delta4TrackEnv(backend=backend, disturbance="none")
        try:
            result = run_episode(env, baselines.make("ssmc", dt=env.dt), seed=0)
        finally:
            env.close()
        assert not result.terminated
        rmse[backend] = np.asarray(result.tracking_rmse_deg)
    gap = np.abs(rmse["analytic"] - rmse["pybullet"]) / rmse["pybullet"]
    print(f"SSMC tracking RMSE (deg) pybullet {rmse['pybullet']}, analytic {rmse['analytic']}")
    assert gap.max() < 0.15
