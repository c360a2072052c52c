"""The Task layer (dm_control's Physics/Task split): what an episode asks of the robot.

A :class:`Task` owns the episode's joint reference, the reward and the task's own end
conditions; the env (:class:`delta4_env.env.Delta4Env`) composes it with a backend, the sensor
model and the safety layer. Every task shares one observation layout
(:mod:`delta4_env.observation`), so the paper's controllers act on any task: they track
``q_ref`` whatever produced it.

Contract of a task (a subclass registered as an entry point of the group ``delta4.tasks``; its
:attr:`Task.env_id` becomes a Gymnasium id):

- ``Task(description, dt, **options)``: an unknown option is a ``TypeError``;
- :meth:`Task.reset(rng)` draws what the episode needs from the env's seeded generator and
  returns its :class:`~delta4_env.trajectories.JointReference` (computed here, once per
  episode; a step only indexes it); :attr:`Task.default_payload` is the mass the task carries;
- :meth:`Task.reward` maps one step's errors to (reward, info terms): per step, cheap;
- :meth:`Task.termination_reason` (optional): a task's own end condition, or None.
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.trajectories import JointReference

if TYPE_CHECKING:
    from delta4_env.backends.base import Backend

DEG2 = (180.0 / math.pi) ** 2


def check_weight(name: str, value: Any) -> float:
    """A finite reward weight >= 0, else ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"reward weight {name!r} must be a finite number >= 0, got {value!r}")
    if value < 0:
        raise ValueError(f"reward weight {name!r} must be >= 0, got {value!r}")
    return float(value)


class Task(abc.ABC):
    """One kind of episode: its reference, reward and end conditions."""

    #: Registry name (the entry point's), e.g. "track".
    name: ClassVar[str]
    #: The Gymnasium id the env registers for this task, e.g. "Delta4Track-v0".
    env_id: ClassVar[str]
    #: Payload (kg) carried by default: added to the plant unless the env is given one.
    default_payload: ClassVar[float] = 0.0

    def __init__(self, description: RobotDescription, dt: float) -> None:
        self.description = description
        self.dt = float(dt)
        self._reference: JointReference | None = None

    @property
    def reference(self) -> JointReference:
        """The current episode's joint reference (after :meth:`reset`)."""
        if self._reference is None:
            raise RuntimeError(f"task {self.name!r}: no episode yet, call reset()")
        return self._reference

    @abc.abstractmethod
    def reset(self, rng: np.random.Generator) -> JointReference:
        """Draw the episode from ``rng`` and return its joint reference."""

    @abc.abstractmethod
    def reward(
        self, k: int, e2: float, eps2: float, a2: float, backend: Backend
    ) -> tuple[float, dict[str, Any]]:
        """(reward, info entries) after step ``k`` (1-based): |e|^2 and |eps|^2 of the true
        tracking and synchronization errors (rad^2), |a|^2 of the clipped action."""

    def termination_reason(self, k: int, backend: Backend) -> str | None:
        """A task's own end condition after step ``k``, or None (the default: none)."""
        return None

    def path_points(self) -> np.ndarray:
        """Points (n, 3) to draw in a rendered frame: the reference path."""
        x = self.reference.x
        return x[:: max(1, len(x) // 200), :3]
