"""Scoring any policy on ``Delta4Track-v0`` with the paper's metrics.

A policy is anything with the stable-baselines3 predictor shape
``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``:
the classical controllers of :mod:`baselines` and the RL agents alike, so both are measured by
the same code. RMSE is eq (37) over the whole run, in degrees (the unit of Tables 2 and 3):
tracking per joint, synchronization per adjacent pair (1&2, 2&3, 3&4, 4&1; eps = H e, eq 7).
Errors are taken from the true joint angles (the simulator's), not the measured ones; the
``measured_*`` figures are the same RMSEs from the env's sensor model (what a rig can score:
its encoders; over the serial backend the two are the same).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from delta4_env.description import RobotDescription
    from delta4_env.trajectories import JointReference

#: Adjacent joint pairs of the synchronization error eps = H e (eq 7), in its order.
PAIRS: tuple[str, ...] = ("1&2", "2&3", "3&4", "4&1")
#: Column names of an episode's metrics in every CSV delta4 writes (:meth:`EpisodeResult.columns`).
METRIC_COLUMNS: tuple[str, ...] = (
    "tracking_rmse_deg",
    "sync_rmse_deg",
    *(f"tracking_j{j + 1}" for j in range(4)),
    *(f"sync_{p.replace('&', '')}" for p in PAIRS),
)


@runtime_checkable
class Predictor(Protocol):
    """Anything that acts: the stable-baselines3 predictor shape (``PolicyPredictor``)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


@runtime_checkable
class Delta4Core(Protocol):
    """What evaluation, the CLI and the residual wrapper read from ``env.unwrapped``: the
    control period, the robot description and the current episode's joint reference.
    :class:`delta4_env.env.Delta4Env` provides it; so can any env that mimics it."""

    dt: float
    description: RobotDescription

    @property
    def reference(self) -> JointReference: ...


def core(env: Any) -> Delta4Core:
    """``env.unwrapped`` checked against :class:`Delta4Core` (TypeError naming what is missing)."""
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, Delta4Core):
        missing = [a for a in ("dt", "description", "reference") if not hasattr(base, a)]
        raise TypeError(
            f"{type(base).__name__} is not a delta4 environment (it lacks {', '.join(missing)}): "
            "wrap a delta4_env.env.Delta4Env"
        )
    return base


@dataclasses.dataclass
class EpisodeTrace:
    """Per-step signals of one episode (rad), for figures."""

    t: np.ndarray
    q_ref: np.ndarray
    q: np.ndarray
    e: np.ndarray
    eps: np.ndarray
    action: np.ndarray


@dataclasses.dataclass
class EpisodeResult:
    """The paper's metrics for one episode, plus what a run needs to be trusted."""

    steps: int
    duration_s: float
    tracking_rmse_deg: list[float]
    sync_rmse_deg: list[float]
    max_closure_error_mm: float | None
    terminated: bool
    termination_reason: str | None
    wall_s: float
    trace: EpisodeTrace | None = None
    #: the RMSEs on the measured angles (the sensor model's; None: the env gives none)
    measured_tracking_rmse_deg: list[float] | None = None
    measured_sync_rmse_deg: list[float] | None = None

    @property
    def mean_tracking_deg(self) -> float:
        return float(np.mean(self.tracking_rmse_deg))

    @property
    def mean_measured_tracking_deg(self) -> float:
        """Tracking RMSE on the measured angles (the true one where there is none)."""
        return float(np.mean(self.measured_tracking_rmse_deg or self.tracking_rmse_deg))

    @property
    def mean_measured_sync_deg(self) -> float:
        return float(np.mean(self.measured_sync_rmse_deg or self.sync_rmse_deg))

    @property
    def mean_sync_deg(self) -> float:
        return float(np.mean(self.sync_rmse_deg))

    def columns(self) -> dict[str, float]:
        """The metrics under :data:`METRIC_COLUMNS`: means, then per joint and per pair."""
        return metric_columns(self.tracking_rmse_deg, self.sync_rmse_deg)


def metric_columns(tracking_deg: list[float], sync_deg: list[float]) -> dict[str, float]:
    """Per-joint tracking and per-pair sync RMSE (deg) under :data:`METRIC_COLUMNS`."""
    values = [float(np.mean(tracking_deg)), float(np.mean(sync_deg))]
    values += [float(v) for v in (*tracking_deg, *sync_deg)]
    return dict(zip(METRIC_COLUMNS, values, strict=True))


def rmse(errors: np.ndarray) -> np.ndarray:
    """Eq (37): sqrt(mean(error^2)) per column."""
    return np.sqrt(np.mean(np.square(errors), axis=0))


def run_episode(
    env: Any, policy: Predictor, seed: int | None = 0, record: bool = False
) -> EpisodeResult:
    """Roll ``policy`` out for one episode of ``env`` (a delta4 env, wrapped or not).

    The RMSEs cover every step the robot completed: an episode that a backend ends early (a
    diverged model, a stopped robot) is scored up to the stop, and its ``termination_reason``
    says why.
    """
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    base = core(env)
    n = base.reference.steps
    e = np.zeros((n, 4))
    eps = np.zeros((n, 4))
    q_m = np.zeros((n, 4))  # the measured angles (info["measured_q"]) and their rows
    rows = np.zeros(n, dtype=np.int64)
    measured = True
    actions = np.zeros((n, 4)) if record else None
    q_true = np.zeros((n, 4)) if record else None
    closure_max: float | None = None
    state = None
    episode_start = np.ones((1,), dtype=bool)
    steps = 0
    terminated = False
    reason = None
    for k in range(n):
        action, state = policy.predict(
            obs, state=state, episode_start=episode_start, deterministic=True
        )
        episode_start = np.zeros((1,), dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated and not np.all(np.isfinite(info["tracking_error"])):
            reason = info.get("termination_reason")  # the step never completed: not scored
            break
        e[k] = info["tracking_error"]
        eps[k] = info["sync_error"]
        if measured and "measured_q" in info:
            q_m[k] = info["measured_q"]
            rows[k] = info["scored_row"]
        else:
            measured = False
        c = info.get("closure_error_m")
        if c is not None and math.isfinite(c):
            closure_max = c if closure_max is None else max(closure_max, c)
        if record:
            actions[k] = action
            q_true[k] = base.reference.q[k + 1] - e[k]
        steps = k + 1
        if terminated or truncated:
            reason = info.get("termination_reason")
            break
    e_m = base.reference.q[rows] - q_m if measured else e  # same instants, measured angles
    eps_m = e_m - e_m[:, [1, 2, 3, 0]]  # eq 7
    # a lead-in (the task's lead_steps: the approach onto a moving start) is run, not scored
    lead = min(int(getattr(getattr(base, "task", None), "lead_steps", 0) or 0), steps)
    if lead:
        e, eps, e_m, eps_m = (x[lead:steps] for x in (e, eps, e_m, eps_m))
        steps -= lead
    else:
        e, eps = e[:steps], eps[:steps]
    trace = None
    if record:
        ref = base.reference
        s = slice(lead + 1, lead + steps + 1)
        trace = EpisodeTrace(
            ref.t[s], ref.q[s], q_true[lead : lead + steps], e, eps, actions[lead : lead + steps]
        )
    return EpisodeResult(
        steps=steps,
        duration_s=steps * base.dt,
        tracking_rmse_deg=np.degrees(rmse(e)).tolist() if steps else [math.nan] * 4,
        sync_rmse_deg=np.degrees(rmse(eps)).tolist() if steps else [math.nan] * 4,
        max_closure_error_mm=None if closure_max is None else closure_max * 1e3,
        terminated=bool(terminated),
        termination_reason=reason,
        wall_s=time.perf_counter() - start,
        trace=trace,
        measured_tracking_rmse_deg=np.degrees(rmse(e_m[:steps])).tolist()
        if measured and steps
        else None,
        measured_sync_rmse_deg=np.degrees(rmse(eps_m[:steps])).tolist()
        if measured and steps
        else None,
    )
