"""``Delta4Track-v0``: track a Cartesian trajectory (the paper's experiment, eq 36 by default).

Reward: -(w_track |e|^2 + w_sync |eps|^2 + w_effort |a|^2) with e = q_ref - q and eps = H e
(eq 7) in degrees, the unit of the paper's Tables 2 and 3; each term is in ``info``
(``reward_tracking``, ``reward_sync``, ``reward_effort``). The reference is computed once, at
construction (IK eq 3 and its exact derivatives); every episode replays it.

``lead_in`` (s, default 0): the episode starts at rest and joins the trajectory's moving start
along the quintic a rig's approach ends with (:func:`delta4_env.trajectories.lead_in`); the
lead-in's :attr:`TrackTask.lead_steps` steps are run but not scored
(:func:`delta4_env.evaluation.run_episode`): a simulation that starts where a rig's approach
ends, the one a serial episode is compared with (docs/hil-agreement.md).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.tasks.base import DEG2, Task, check_weight
from delta4_env.trajectories import (
    JointReference,
    Trajectory,
    joint_reference,
    resolve,
    with_lead_in,
)

if TYPE_CHECKING:
    from delta4_env.backends.base import Backend


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms: squared tracking error and synchronization error (deg^2)
    and squared normalized action."""

    tracking: float = 1.0
    sync: float = 1.0
    effort: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_weight(f.name, getattr(self, f.name)))


class TrackTask(Task):
    """Follow ``trajectory`` (a built-in name, a :class:`Trajectory` or a callable) for
    ``duration`` s (default: its period)."""

    name: ClassVar[str] = "track"
    env_id: ClassVar[str] = "Delta4Track-v0"

    def __init__(
        self,
        description: RobotDescription,
        dt: float,
        *,
        trajectory: str | Trajectory = "circle",
        duration: float | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        lead_in: float = 0.0,
    ) -> None:
        super().__init__(description, dt)
        if isinstance(lead_in, bool) or not (
            isinstance(lead_in, int | float) and 0.0 <= lead_in <= 10.0
        ):
            raise ValueError(f"lead_in must be 0..10 s, got {lead_in!r}")
        self.trajectory = resolve(trajectory)
        self.duration = float(self.trajectory.period if duration is None else duration)
        if isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        self.reward_weights = reward_weights or RewardWeights()
        w = self.reward_weights
        self._weights = (w.tracking * DEG2, w.sync * DEG2, w.effort)
        self._reference = joint_reference(description, self.trajectory, self.duration, self.dt)
        #: steps of the lead-in before the trajectory's first sample (not scored)
        self.lead_steps = 0
        if lead_in:
            self._reference, self.lead_steps = with_lead_in(
                description, self._reference, self.dt, float(lead_in)
            )

    def reset(self, rng: np.random.Generator) -> JointReference:
        """The same reference every episode (the trajectory draws nothing)."""
        return self.reference

    def reward(
        self, k: int, e2: float, eps2: float, a2: float, backend: Backend
    ) -> tuple[float, dict[str, Any]]:
        w_track, w_sync, w_effort = self._weights
        r_track, r_sync, r_effort = -w_track * e2, -w_sync * eps2, -w_effort * a2
        terms = {"reward_tracking": r_track, "reward_sync": r_sync, "reward_effort": r_effort}
        reward = r_track + r_sync + r_effort
        return (reward if reward > -1e12 else -1e12), terms  # also maps NaN to -1e12


__all__ = ["RewardWeights", "TrackTask"]
