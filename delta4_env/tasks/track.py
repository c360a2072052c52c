"""``Delta4Track``: track a Cartesian trajectory (the paper's experiment, eq 36 by default).

Reward of a control step (docs/environment.md, "Rewards"):

    r = 1 / (1 + x),   x = w_track mean_j(e_j^2) / b^2 + w_sync mean_j(eps_j^2) / b^2
                           + w_effort mean_j(a_j^2)

with e = q_ref - q and eps = H e (eq 7) the true errors in degrees, b = ``band`` (1 deg) and a
the applied action. A step tracking within the band earns ~1 (SSMC on the circle: 0.99), a
failing one ~0; the env's terminations earn nothing from then on. The terms x_track, x_sync,
x_effort are in ``info`` (``cost_tracking``, ``cost_sync``, ``cost_effort``).

``trajectory`` is one trajectory or a pool of them (a sequence; ``weights`` for the draw): the
joint reference of each is computed once, at construction (IK eq 3 and its exact
derivatives); each episode draws one from the env's seeded generator (a pool of one draws
nothing, so a single trajectory's episodes are the same as ever).

``lead_in`` (s, default 0): the episode starts at rest and joins the trajectory's moving start
along the quintic a rig's approach ends with (:func:`delta4_env.trajectories.lead_in`); the
lead-in's :attr:`TrackTask.lead_steps` steps are run but not scored
(:func:`delta4_env.evaluation.run_episode`): a simulation that starts where a rig's approach
ends, the one a serial episode is compared with (docs/hil-agreement.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.errors import ArgumentError
from delta4_env.tasks.base import DEG2, StepSignals, Task, bounded, check_weight
from delta4_env.trajectories import (
    JointReference,
    Trajectory,
    joint_reference,
    resolve,
    with_lead_in,
)

if TYPE_CHECKING:
    from delta4_env.backends.base import Backend

#: The error (deg RMS over the joints) at which a step's reward is 0.5 x its best.
DEFAULT_BAND_DEG = 1.0


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the cost terms: tracking and synchronization errors (per ``band``^2) and the
    squared normalized action."""

    tracking: float = 1.0
    sync: float = 1.0
    effort: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(
                self, f.name, check_weight(f"{f.name} weight", getattr(self, f.name))
            )


class TrackTask(Task):
    """Follow ``trajectory`` (a built-in name, a :class:`Trajectory`, a callable, or a pool of
    them) for ``duration`` s (default: the drawn trajectory's period)."""

    name: ClassVar[str] = "track"
    env_id: ClassVar[str] = "Delta4Track"

    def __init__(
        self,
        description: RobotDescription,
        dt: float,
        *,
        trajectory: Any = "circle",
        duration: float | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        band: float = DEFAULT_BAND_DEG,
        weights: Sequence[float] | None = None,
        lead_in: float = 0.0,
    ) -> None:
        super().__init__(description, dt)
        if isinstance(lead_in, bool) or not (
            isinstance(lead_in, int | float) and 0.0 <= lead_in <= 10.0
        ):
            raise ArgumentError("lead_in", f"must be 0..10 s, got {lead_in!r}")
        specs = list(trajectory) if _is_pool(trajectory) else [trajectory]
        if not specs:
            raise ArgumentError(
                "trajectory", "must name at least one trajectory, got an empty pool"
            )
        self.pool: tuple[Trajectory, ...] = tuple(resolve(s) for s in specs)
        self.weights = _draw_weights(weights, len(self.pool))
        if isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        self.reward_weights = reward_weights or RewardWeights()
        self.band = check_weight("band", band)
        if self.band <= 0:
            raise ArgumentError("band", f"must be an error > 0 deg, got {band!r}")
        w = self.reward_weights
        scale = DEG2 / (4.0 * self.band**2)  # mean over the joints, per band^2
        self._weights = (w.tracking * scale, w.sync * scale, w.effort / 4.0)
        refs = [
            joint_reference(
                description, traj, float(traj.period if duration is None else duration), self.dt
            )
            for traj in self.pool
        ]
        leads = [0] * len(refs)
        if lead_in:  # each reference preceded by its lead-in (none if it starts at rest)
            for i, ref in enumerate(refs):
                refs[i], leads[i] = with_lead_in(description, ref, self.dt, float(lead_in))
        self._references = tuple(refs)
        self._leads = tuple(leads)
        self._index = 0
        self._reference = self._references[0]

    @property
    def lead_steps(self) -> int:
        """Steps of the current episode's lead-in before its trajectory's first sample (not
        scored)."""
        return self._leads[self._index]

    @classmethod
    def default_duration(cls) -> float:
        """The default trajectory's period (the paper's circle: 10 s)."""
        return float(resolve("circle").period)

    @property
    def trajectory(self) -> Trajectory:
        """The current episode's trajectory (the first of the pool before any reset)."""
        return self.pool[self._index]

    @property
    def label(self) -> str:
        return self.trajectory.name

    def reset(self, rng: np.random.Generator) -> JointReference:
        """The drawn trajectory's reference (a pool of one draws nothing from ``rng``)."""
        if len(self.pool) > 1:
            self._index = int(rng.choice(len(self.pool), p=self.weights))
        self._reference = self._references[self._index]
        return self._reference

    def reward(
        self, k: int, signals: StepSignals, backend: Backend
    ) -> tuple[float, dict[str, Any]]:
        return self._score(signals)

    def rewards(
        self, k: np.ndarray, signals: StepSignals, slots: Any, poses: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:meth:`reward` of a batch, in one expression (the same arithmetic)."""
        return self._score(signals)

    def _score(self, signals: StepSignals) -> tuple[Any, dict[str, Any]]:
        """(1 / (1 + x), the cost terms) of floats or of arrays alike."""
        w_track, w_sync, w_effort = self._weights
        x_track, x_sync = w_track * signals.e2, w_sync * signals.eps2
        x_effort = w_effort * signals.a2
        terms = {"cost_tracking": x_track, "cost_sync": x_sync, "cost_effort": x_effort}
        return bounded(x_track + x_sync + x_effort), terms

    @property
    def references(self) -> tuple[JointReference, ...]:
        """The pool's joint references (one per trajectory, computed at construction)."""
        return self._references


def _is_pool(spec: Any) -> bool:
    return isinstance(spec, list | tuple)


def _draw_weights(weights: Sequence[float] | None, n: int) -> np.ndarray | None:
    """Normalized draw probabilities of a pool of ``n`` (None: uniform)."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ArgumentError(
            "weights", f"must be {n} finite numbers >= 0 with a positive sum, got {weights!r}"
        )
    return w / w.sum()


__all__ = ["DEFAULT_BAND_DEG", "RewardWeights", "TrackTask"]
