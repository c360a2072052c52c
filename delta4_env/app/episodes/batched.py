"""A chunk of scenarios stepped together on the analytic backend's batch kernel.

Every (scenario, controller) episode is one robot of one
:meth:`~delta4_env.backends.analytic.AnalyticBatch.from_plants` batch (each robot its own
plant: friction, ripple and its phases, payload, external force), and each controller computes
all its robots in one call. Per step, the arithmetic of the single-robot environment is reused,
robot by robot inside two compiled loops: :func:`delta4_env._kernels.command` (action clip,
actuator fault, safety limits) and :func:`delta4_env._kernels.sense` (encoder quantization,
velocity by backward difference, noise, observation, termination), and between them the drive
chain of :mod:`delta4_env.actuators` (transport delay, per-drive gain and offset, torque lag)
through its own kernel :func:`delta4_env.actuators.actuate`, each robot with its own state. The
noise is drawn from each episode's own generator in the env's order, so a batched episode reproduces
``Delta4TrackEnv(backend="analytic")`` + :func:`delta4_env.evaluation.run_episode` on the same
scenario (tests/test_studies_batched.py; the RMSEs agree to rounding).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
from numba import njit

from delta4_env import _kernels, kinematics, observation
from delta4_env import description as description_mod
from delta4_env import disturbances as dist_mod
from delta4_env.actuators import DriveChain, actuate
from delta4_env.app.episodes import single as episodes
from delta4_env.app.episodes.scenarios import Scenario
from delta4_env.plant_spec import episode_plant
from delta4_env.safety import SafetyLimits
from delta4_env.trajectories import joint_reference, resolve

CONTROL_HZ = 1000.0
MAX_CLOSURE_ERROR = 2e-3  # m, the env's default (the analytic loops never open)
NOISE_BLOCK = 1024  # steps of noise drawn at once per scenario


def available() -> bool:
    """True when the analytic backend has per-robot plants (``AnalyticBatch.from_plants``)."""
    try:
        from delta4_env.backends.analytic import AnalyticBatch
    except ImportError:  # pragma: no cover - part of the package
        return False
    return hasattr(AnalyticBatch, "from_plants")


# ---- compiled loops over the robots (each robot: the env's own kernels) -------------------
# Not cached on disk: numba's cache does not notice a change of the _kernels functions these
# call; compiling takes ~1-2 s once per worker process.
@njit(cache=False)
def command_batch(actions, fault_joint, fault_start, t, q_meas, dq_meas, params, alive, tau):
    """tau[i] = :func:`_kernels.command` of robot i (fault active from ``fault_start[i]``).
    Returns the number of robots with a non-finite action."""
    bad = 0
    for i in range(actions.shape[0]):
        if not alive[i]:
            tau[i, :] = 0.0
            continue
        joint = fault_joint[i] if t >= fault_start[i] else -1
        _, safe, status, _ = _kernels.command(
            actions[i].astype(np.float64), joint, q_meas[i], dq_meas[i], params[i]
        )
        if status == _kernels.STATUS_NONFINITE:
            bad += 1
        tau[i, :] = safe
    return bad


@njit(cache=False)
def sense_batch(q, dq, q_noise, dq_noise, q_prev, ref_row, bounds, params, obs, e, eps, code):
    """Robot by robot :func:`_kernels.sense` (closure gap 0: the analytic loops are closed);
    writes obs, e, eps, the measured state (into q_prev, dq_noise's companion) and the
    termination code. Returns the measured (q, dq) arrays."""
    n = q.shape[0]
    qm_all = np.empty((n, 4))
    dqm_all = np.empty((n, 4))
    zero = np.zeros(4)
    for i in range(n):
        o, ei, epsi, _, _, _, qm, dqm, c, _ = _kernels.sense(
            q[i], dq[i], q_noise[i], dq_noise[i], q_prev[i], ref_row, bounds, params[i], 0.0, zero
        )
        obs[i, :] = o
        e[i, :] = ei
        eps[i, :] = epsi
        qm_all[i, :] = qm
        dqm_all[i, :] = dqm
        code[i] = c
    return qm_all, dqm_all


@njit(cache=False)
def drive_batch(tau, alive, active, primed, history, heads, lag, params):
    """The drive chain of every alive robot whose chain is ``active``, in place on ``tau``:
    :func:`delta4_env.actuators.actuate` with the robot's own ring ``history[i]``, head, lag
    state and parameters; on a robot's first call the chain is primed with its command (the
    drive has been holding it, as :class:`delta4_env.actuators.DriveChain` does)."""
    for i in range(tau.shape[0]):
        if not (alive[i] and active[i]):
            continue
        if not primed[i]:
            for r in range(history.shape[1]):
                history[i, r, :] = tau[i]
            for j in range(4):
                lag[i, j] = params[i, 4 + j] * tau[i, j] + params[i, 8 + j]
            primed[i] = True
        out, heads[i] = actuate(tau[i].copy(), history[i], heads[i], lag[i], params[i])
        tau[i, :] = out


def warm_up() -> None:
    """Compile the loops now (one call each on dummy data)."""
    n = 1
    z = np.zeros((n, 4))
    size = observation.SIZE
    bounds = np.stack((np.full(size, -1.0, np.float32), np.full(size, 1.0, np.float32)))
    sense_batch(
        z, z, z, z, z, np.zeros(observation.REF_SIZE), bounds,
        np.array([[0.0, 0.0, 1.0, -1.0, 1.0]]), np.zeros((n, size), np.float32), z.copy(),
        z.copy(), np.zeros(n, np.int64),
    )  # fmt: skip
    command_batch(
        np.zeros((n, 4), np.float32), np.array([-1]), np.array([math.inf]), 0.0, z, z,
        np.array([[1.0, 1.0, 1.0, -1.0, 1.0, 1.0]]), np.ones(n, np.bool_), z.copy(),
    )  # fmt: skip
    drive_batch(
        z.copy(), np.ones(n, np.bool_), np.ones(n, np.bool_), np.zeros(n, np.bool_),
        np.zeros((n, 2, 4)), np.zeros(n, np.int64), z.copy(),
        np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]]),
    )  # fmt: skip


# ---- one chunk ---------------------------------------------------------------------------
@dataclasses.dataclass
class _Episode:
    """What a scenario needs at reset, as the env prepares it."""

    plant: Any
    pose0: np.ndarray
    sensors: dist_mod.SensorModel
    rng: np.random.Generator
    fault: dist_mod.ActuatorFault | None
    drive: DriveChain


def _prepare(scn: Scenario, desc: Any, ref: Any, dt: float) -> _Episode:
    """The env's reset for this scenario: the seeded generator, the ripple phases it draws."""
    from gymnasium.utils import seeding

    dist = scn.disturbances()
    plant = dist_mod.make_plant(desc, dist)
    rng, _ = seeding.np_random(scn.episode_seed)
    plant = episode_plant(plant, dist, rng)
    pose0 = ref.x[0]
    if plant.description is not desc:
        pose0, _ = kinematics.forward(plant.description, ref.q[0], pose0)
    sensors = dist_mod.SensorModel(desc, dist)
    return _Episode(plant, np.asarray(pose0), sensors, rng, dist.fault, DriveChain(dist, dt))


class _Noise:
    """Each scenario's noise, drawn from its own generator in the env's order (per step: 4
    angle values if angle std > 0, then 4 velocity values if velocity std > 0)."""

    def __init__(self, eps: list[_Episode]) -> None:
        self.eps = eps
        self.a = np.array([e.sensors.angle_std for e in eps])
        self.v = np.array([e.sensors.velocity_std for e in eps])
        self.any = bool(np.any(self.a) or np.any(self.v))
        self.k0 = 0
        self.block_q = np.zeros((0, len(eps), 4))
        self.block_dq = np.zeros((0, len(eps), 4))

    def _refill(self) -> None:
        n = len(self.eps)
        bq = np.zeros((NOISE_BLOCK, n, 4))
        bdq = np.zeros((NOISE_BLOCK, n, 4))
        for i, ep in enumerate(self.eps):
            width = 4 * (int(self.a[i] > 0) + int(self.v[i] > 0))
            if not width:
                continue
            z = ep.rng.standard_normal((NOISE_BLOCK, width))
            col = 0
            if self.a[i] > 0:
                bq[:, i] = self.a[i] * z[:, :4]
                col = 4
            if self.v[i] > 0:
                bdq[:, i] = self.v[i] * z[:, col : col + 4]
        self.block_q, self.block_dq = bq, bdq

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Noise of step k (0 = reset) per scenario, or None when no scenario has noise."""
        if not self.any:
            return None
        j = k - self.k0
        if j >= len(self.block_q) or j < 0:
            self.k0 = k
            self._refill()
            j = 0
        return self.block_q[j], self.block_dq[j]


def run_scenarios(
    scns: list[Scenario],
    controllers: list[str],
    trajectory: str,
    duration: float,
    description: str | description_mod.RobotDescription | None = None,
    integrator: str = "euler",
) -> list[dict[str, Any]]:
    """Rows (as :func:`delta4_env.app.episodes.single.run_scenarios`) of every controller on every
    scenario, all stepped in one batch of len(scns) x len(controllers) robots. A scenario is
    anything with ``disturbances()``, ``episode_seed`` and ``as_dict()`` (a :class:`Scenario`);
    ``description`` a path, a description, or None (the shipped one)."""
    from delta4_env.backends.analytic import OK, AnalyticBatch

    t_start = time.perf_counter()
    if isinstance(description, description_mod.RobotDescription):
        desc = description
    else:
        desc = description_mod.load(description)
    dt = 1.0 / CONTROL_HZ
    ref = joint_reference(desc, resolve(trajectory), float(duration), dt)
    ref_block = np.concatenate([ref.q, ref.dq, ref.ddq], axis=1)
    steps = ref.steps
    eps_list = [_prepare(s, desc, ref, dt) for s in scns]
    ns, nc = len(scns), len(controllers)
    n = ns * nc  # robot r = c * ns + s
    scn_of = np.tile(np.arange(ns), nc)
    plants = [eps_list[s].plant for s in scn_of]
    batch = AnalyticBatch.from_plants(plants, dt, 1, integrator=integrator, strict=False)
    q0 = np.broadcast_to(ref.q[0], (n, 4))
    dq0 = np.broadcast_to(ref.dq[0], (n, 4))
    batch.reset(q0, dq0, np.stack([eps_list[s].pose0 for s in scn_of]))

    safety = SafetyLimits.from_description(desc)
    command_params = np.empty((n, 6))
    sense_params = np.empty((n, 5))
    fault_joint = np.full(n, -1, dtype=np.int64)
    fault_start = np.full(n, math.inf)
    force = np.zeros((n, 3))
    force_on = np.full(n, math.inf)
    force_off = np.full(n, -math.inf)
    for r, s in enumerate(scn_of):
        ep = eps_list[s]
        f = ep.fault
        command_params[r] = [
            desc.peak_torque,
            f.scale if f is not None else 1.0,
            safety.torque,
            safety.lower,
            safety.upper,
            safety.velocity,
        ]
        if f is not None:
            fault_joint[r], fault_start[r] = f.joint, f.start
        sens = ep.sensors
        sense_params[r] = [
            sens.resolution,
            dt if sens.velocity_from_difference else 0.0,
            MAX_CLOSURE_ERROR,
            desc.joint_lower,
            desc.joint_upper,
        ]
        ext = ep.plant.external_force
        if any(ext.force):
            force[r], force_on[r], force_off[r] = ext.force, ext.t_on, ext.t_off
    chains = [eps_list[s].drive for s in scn_of]
    drive_active = np.array([ch.active for ch in chains], dtype=np.bool_)
    drive_primed = np.zeros(n, dtype=np.bool_)
    ring = max(ch.history.shape[0] for ch in chains)
    drive_history = np.zeros((n, ring, 4))
    drive_heads = np.zeros(n, dtype=np.int64)
    drive_lag = np.zeros((n, 4))
    drive_params = np.stack([ch.params for ch in chains])
    any_drive = bool(drive_active.any())
    reset_params = sense_params.copy()
    reset_params[:, 1] = 0.0
    space = observation.space(desc)
    bounds = np.stack((space.low, space.high))

    policies = [episodes.make_policy(spec, dt, desc) for spec in controllers]
    for p in policies:
        p.reset()
    limits = np.repeat(
        [episodes.output_limit(p) * episodes.SATURATION_MARGIN for p in policies], ns
    )
    noise = _Noise(eps_list)
    zeros = np.zeros((n, 4))

    def noise_rows(k: int) -> tuple[np.ndarray, np.ndarray]:
        drawn = noise.at(k)
        if drawn is None:
            return zeros, zeros
        return drawn[0][scn_of], drawn[1][scn_of]

    obs = np.empty((n, observation.SIZE), dtype=np.float32)
    e = np.empty((n, 4))
    eps = np.empty((n, 4))
    code = np.zeros(n, dtype=np.int64)
    qn, dqn = noise_rows(0)
    q_meas, dq_meas = sense_batch(
        batch.q, batch.dq, qn, dqn, batch.q.copy(), ref_block[0], bounds, reset_params, obs, e,
        eps, code,
    )  # fmt: skip
    alive = np.ones(n, dtype=np.bool_)
    ended = np.zeros(n, dtype=np.int64)  # steps taken (0: still running)
    sum_e2 = np.zeros((n, 4))
    sum_eps2 = np.zeros((n, 4))
    saturated = np.zeros(n, dtype=np.int64)
    reason = [""] * n
    actions = np.empty((n, 4), dtype=np.float32)
    tau = np.zeros((n, 4))
    f_ext = np.zeros((n, 3))
    has_force = bool(np.any(force))
    first = np.ones(ns, dtype=bool)
    later = np.zeros(ns, dtype=bool)
    for k in range(1, steps + 1):
        for c, p in enumerate(policies):
            rows = slice(c * ns, (c + 1) * ns)
            a, _ = p.predict(obs[rows], episode_start=first if k == 1 else later)
            actions[rows] = a
        saturated += alive & np.any(np.abs(actions) >= limits[:, None], axis=1)
        t = (k - 1) * dt
        if command_batch(
            actions, fault_joint, fault_start, t, q_meas, dq_meas, command_params, alive, tau
        ):
            raise ValueError("a controller produced a non-finite action")
        if any_drive:  # delay, analog gain/offset, torque lag (delta4_env.actuators)
            drive_batch(
                tau, alive, drive_active, drive_primed, drive_history, drive_heads, drive_lag,
                drive_params,
            )  # fmt: skip
        if has_force:
            tb = batch.t
            on = (force_on <= tb) & (tb < force_off)
            f_ext[:] = np.where(on[:, None], force, 0.0)
        batch.step(tau, f_ext if has_force else None)
        qn, dqn = noise_rows(k)
        q_meas, dq_meas = sense_batch(
            batch.q, batch.dq, qn, dqn, q_meas, ref_block[k], bounds, sense_params, obs, e, eps,
            code,
        )  # fmt: skip
        broken = alive & (batch.status != OK)
        if broken.any():  # the env's _broken(): NaN errors on this step, episode over
            e[broken] = np.nan
            eps[broken] = np.nan
        sum_e2[alive] += np.square(e[alive])
        sum_eps2[alive] += np.square(eps[alive])
        stop = alive & (broken | (code != _kernels.TERM_NONE))
        for r in np.flatnonzero(stop):
            reason[r] = _reason(int(code[r]), bool(broken[r]), batch, r)
        ended[stop] = k
        alive &= ~stop
        if not alive.any():
            break
    ended[alive] = steps
    wall = (time.perf_counter() - t_start) / n
    rows_out = []
    for r in sorted(range(n), key=lambda r: (int(scn_of[r]), r // ns)):  # scenario-major
        s, c = int(scn_of[r]), r // ns
        m = ended[r]
        tr = np.degrees(np.sqrt(sum_e2[r] / m)).tolist()
        sy = np.degrees(np.sqrt(sum_eps2[r] / m)).tolist()
        result = _Result(tr, sy, int(m), m < steps or bool(reason[r]), reason[r] or None, wall)
        row = {"controller": controllers[c], **scns[s].as_dict()}
        row.update(episodes.metrics_row(result, saturated[r] / m))
        rows_out.append(row)
    return rows_out


@dataclasses.dataclass
class _Result:
    """The fields of an EpisodeResult that :func:`episodes.metrics_row` reads."""

    tracking_rmse_deg: list[float]
    sync_rmse_deg: list[float]
    steps: int
    terminated: bool
    termination_reason: str | None
    wall_s: float


def _reason(code: int, broken: bool, batch: Any, r: int) -> str:
    if broken:
        return f"analytic backend: robot diverged (status {int(batch.status[r])})"
    if code == _kernels.TERM_NONFINITE:
        return "non-finite joint state"
    if code == _kernels.TERM_CLOSURE:
        return "loop-closure error"
    q = np.degrees(batch.q[r])
    return f"joint limit hit (q = {np.round(q, 2).tolist()} deg)"
