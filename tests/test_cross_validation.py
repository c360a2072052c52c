"""Three engines, one robot: PyBullet, MuJoCo and the analytic eq (5) model agree.

Each model is built from the same description and nothing else: PyBullet and MuJoCo simulate
the closed chain (uniform bars and rods, two platform halves, eight loop constraints), the
analytic model integrates eq (5) in joint space with the exact uniform-rod mass matrix. None
has stops, damping or contacts. What is compared:

- statics: the torque that holds each engine still at 20 poses is the analytic G(q);
- open loop (holding torque plus 0.05 N*m at 2 Hz, 0.5 s, three poses), in % of the
  excursion: converged (MuJoCo RK4 at 0.25 ms, analytic ROS2 at 0.25 ms) the analytic model and
  MuJoCo are the same model (measured 4-6e-5 %); PyBullet (2 substeps) is 0.14-0.20 % off the
  converged reference; at the shipped 1 ms settings the three stay within 0.6 %;
- a passive fall: the energy each integrator loses in 0.2 s, and 0.3 s of free fall past the
  old PyBullet stop (85 deg) in all three;
- SSMC on the paper circle, disturbances off: the tracking RMSEs agree to 0.01 %.

Every test prints its measured figures (``pytest -s``).
"""

from __future__ import annotations

import numpy as np
import pytest
from poses import reachable_poses

from delta4_env import description, kinematics
from delta4_env.backends import analytic as an
from delta4_env.backends import make_backend
from delta4_env.backends.base import PlantConfig

pytest.importorskip("delta4_env.backends.pybullet.backend")
pytest.importorskip("mujoco")

DESC = description.load()
PLANT = PlantConfig(DESC)
DT = 1e-3
ENGINES = ("pybullet", "mujoco")
OPEN_LOOP_POSES = [
    np.asarray(DESC.home_pose, dtype=float),
    np.array([0.05, -0.08, -0.55, 0.3]),
    np.array([-0.1, 0.1, -0.45, -0.2]),
]


def holding_torque(be, q: np.ndarray, x: np.ndarray, g_ff: np.ndarray) -> np.ndarray:
    """Steady torque that holds the engine at q: stiff joint PD plus gravity feed-forward.

    At rest the applied torque is the engine's own G (whatever the feed-forward); the PD only
    closes the gap, and q_ss - q = (G_engine - g_ff) / Kp stays below 1e-5 rad.
    """
    kp, kd = 300.0, 3.0  # N m/rad, N m s/rad: settles in ~0.1 s
    be.reset(q, np.zeros(4), x)
    taus = []
    for _ in range(400):
        qq, dq = be.joint_state()
        tau = g_ff + kp * (q - qq) - kd * dq
        be.step(tau)
        taus.append(tau)
    qq, dq = be.joint_state()
    assert np.abs(dq).max() < 1e-4 and np.abs(qq - q).max() < 1e-4  # really at rest there
    return np.mean(taus[-50:], axis=0)


@pytest.mark.parametrize("engine", ENGINES)
def test_static_holding_torques_are_the_analytic_gravity(engine: str):
    poses = reachable_poses(
        DESC, 20, 11, (-0.15, -0.15, -0.62, -0.6), (0.15, 0.15, -0.42, 0.6), include_home=True
    )
    be = make_backend(engine, PLANT, DT)
    try:
        worst = 0.0
        for x in poses:
            q = kinematics.inverse(DESC, x)
            g = an.gravity_torque(DESC, q, x)
            held = holding_torque(be, q, x, g)
            worst = max(worst, float(np.abs(held - g).max() / np.abs(g).max()))
    finally:
        be.close()
    print(f"\n{engine}: static holding torque vs analytic G, worst relative gap {worst:.2e}")
    assert worst < {"pybullet": 1e-3, "mujoco": 1e-5}[engine]  # measured 1.7e-4, 3.9e-7


def open_loop(be, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint response to the start pose's holding torque plus a small sinusoid, 0.5 s."""
    q0 = kinematics.inverse(DESC, x0)
    g0 = an.gravity_torque(DESC, q0, x0)
    t = np.arange(500) * DT
    taus = g0 + 0.05 * np.sin(2 * np.pi * 2.0 * t[:, None] + np.arange(4) * np.pi / 2)
    be.reset(q0, np.zeros(4), x0)
    out = np.empty((len(t), 4))
    for k, tau in enumerate(taus):
        be.step(tau)
        out[k] = be.joint_state()[0]
    return q0, out


#: The models of the open-loop comparison: (backend, substeps, options).
MODELS = {
    "mujoco-rk4": ("mujoco", 4, {"integrator": "RK4"}),  # the converged reference
    "analytic-ros2": ("analytic", 4, {"integrator": "ros2"}),
    "pybullet-2x": ("pybullet", 2, {}),
    "mujoco": ("mujoco", 1, {}),
    "analytic": ("analytic", 1, {}),
    "pybullet": ("pybullet", 1, {}),
}


@pytest.fixture(scope="module")
def responses() -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    out = {}
    for key, (name, substeps, options) in MODELS.items():
        be = make_backend(name, PLANT, DT, substeps, **options)
        try:
            out[key] = [open_loop(be, x0) for x0 in OPEN_LOOP_POSES]
            gap = be.closure_error()
            assert gap is None or gap < 1e-5
        finally:
            be.close()
    return out


# (model, reference, tolerance in % of the excursion); measured at the three poses:
OPEN_LOOP_CASES = [
    ("analytic-ros2", "mujoco-rk4", 1e-3),  # 3.6e-5, 5.4e-5, 6.3e-5 %: the same model
    ("pybullet-2x", "mujoco-rk4", 0.3),  # 0.135, 0.162, 0.203 %
    ("mujoco", "mujoco-rk4", 0.5),  # 0.28, 0.35, 0.32 %: Euler at 1 ms
    ("analytic", "mujoco", 0.02),  # 0.006, 0.007, 0.008 %: both Euler at 1 ms
    ("pybullet", "mujoco", 0.8),  # 0.018, 0.14, 0.54 %: PyBullet's 50 iterations at 1 ms
]


@pytest.mark.parametrize(
    ("model", "reference", "tol"),
    OPEN_LOOP_CASES,
    ids=[f"{m}-vs-{r}" for m, r, _ in OPEN_LOOP_CASES],
)
def test_open_loop_responses_agree(responses, model: str, reference: str, tol: float):
    """max |q_model - q_reference| over 0.5 s, in % of the reference's largest excursion."""
    gaps = []
    for (q0, q_ref), (_, q_model) in zip(responses[reference], responses[model], strict=True):
        excursion = np.abs(q_ref - q0).max()
        assert excursion > np.radians(2.0)  # a real motion, not a static check
        gaps.append(100.0 * np.abs(q_model - q_ref).max() / excursion)
    print(f"\nopen loop {model} vs {reference}: " + ", ".join(f"{g:.2e} %" for g in gaps))
    assert max(gaps) < tol


def _energy(be) -> float:
    if hasattr(be, "energy"):
        return be.energy()
    q, dq = be.joint_state()
    return float(an.energy(DESC, q, dq, be.platform_pose()))


def test_passive_fall_energy_per_backend():
    """0.2 s of free fall from home at zero torque (~1.55 J of kinetic energy gained): the
    converged integrators keep the energy; at 1 ms PyBullet and MuJoCo lose the same ~10 mJ
    (semi-implicit Euler's own loss; Bullet's default link damping added 24 mJ more)."""
    q0 = kinematics.inverse(DESC, OPEN_LOOP_POSES[0])
    lost = {}
    for key in ("mujoco-rk4", "analytic-ros2", "pybullet", "mujoco", "analytic"):
        name, substeps, options = MODELS[key]
        be = make_backend(name, PLANT, DT, substeps, **options)
        try:
            be.reset(q0, np.zeros(4), OPEN_LOOP_POSES[0])
            e0 = _energy(be)
            for _ in range(200):
                be.step(np.zeros(4))
            lost[key] = e0 - _energy(be)
        finally:
            be.close()
    print(
        "\npassive fall 0.2 s, energy lost (mJ): "
        + ", ".join(f"{k} {v * 1e3:.3f}" for k, v in lost.items())
    )
    assert abs(lost["mujoco-rk4"]) < 1e-4 and abs(lost["analytic-ros2"]) < 1e-4
    assert abs(lost["pybullet"] - lost["mujoco"]) < 1e-3  # measured 10.42 and 10.37 mJ
    for key in ("pybullet", "mujoco", "analytic"):
        assert 0.0 < lost[key] < 0.015


def test_free_fall_past_the_old_stop_agrees():
    """No backend has stops: 0.3 s of free fall takes every arm past 100 deg in all three."""
    x0 = OPEN_LOOP_POSES[0]
    q0 = kinematics.inverse(DESC, x0)
    q = {}
    for name in ("pybullet", "mujoco", "analytic"):
        be = make_backend(name, PLANT, DT)
        try:
            be.reset(q0, np.zeros(4), x0)
            for _ in range(300):
                be.step(np.zeros(4))
            q[name] = np.degrees(be.joint_state()[0])
        finally:
            be.close()
    print(f"\nfree fall 0.3 s, q (deg): {q}")
    for name, qq in q.items():
        assert np.all(qq > 100.0), name
        np.testing.assert_allclose(qq, q["mujoco"], atol=0.1, err_msg=name)  # measured 0.05


def test_ssmc_tracking_on_the_circle_agrees_on_the_three_backends():
    """SSMC on the full paper circle, disturbances off (measured: within 3.1e-6 relative;
    the error is mostly the gravity sag G(q) / Kp, and the three G agree)."""
    import baselines
    from delta4_env.env import Delta4TrackEnv
    from delta4_env.evaluation import run_episode

    rmse = {}
    for backend in ("pybullet", "mujoco", "analytic"):
        env = Delta4TrackEnv(backend=backend, disturbance="none")
        try:
            result = run_episode(env, baselines.make("ssmc", dt=env.dt), seed=0)
        finally:
            env.close()
        assert not result.terminated
        rmse[backend] = np.asarray(result.tracking_rmse_deg)
    for backend, value in rmse.items():
        gap = np.abs(value - rmse["mujoco"]) / rmse["mujoco"]
        print(f"\nSSMC tracking RMSE (deg) {backend}: {value}, vs mujoco {gap.max():.2e}")
        assert gap.max() < 1e-4
