"""The Task layer (dm_control's Physics/Task split): what an episode asks of the robot.

A :class:`Task` owns what differs between tasks: the episode's joint reference, the reward and
the task's own signals in ``info``, its own end conditions and the observation's extras. The
env (:class:`delta4_env.env.Delta4Env`) composes it with a backend, the sensor model, the
command path and the safety layer, and knows no task by name. Every task shares the observation
layout of :mod:`delta4_env.observation` (so the paper's controllers act on any task: they
track ``q_ref`` whatever produced it) and may append extras to it.

Contract of a task (a subclass registered as an entry point of the group ``delta4.tasks``; its
:attr:`Task.env_id` names its Gymnasium ids, :mod:`delta4_env.registration`):

- ``Task(description, dt, **options)``: ``dt`` is the control period; an unknown option is a
  ``TypeError``, a bad value a ``ValueError`` naming the option;
- :meth:`Task.reset(rng)` draws what the episode needs from the env's seeded generator and
  returns its :class:`~delta4_env.trajectories.JointReference` (computed here or at
  construction, once per episode at most: a step only indexes it);
- :meth:`Task.reward` maps one control step's signals (:class:`StepSignals`) to
  ``(reward, info terms)``: cheap, per step. Rewards follow one rule (docs/environment.md): a
  step's reward is in (0, 1], 1 for a perfect step, so that ending an episode early (the env's
  terminations earn 0 from then on) can never beat surviving;
- :meth:`Task.termination_reason` (optional): a task's own end condition, or None;
- :attr:`Task.extra_size`, :meth:`Task.extra_bounds`, :meth:`Task.extras` (optional): values
  appended to the observation (none by default);
- :attr:`Task.default_payload`: the mass (kg) the task carries; :attr:`Task.label`: how results
  name the episode (the trajectory's name for tracking).
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.errors import ArgumentError
from delta4_env.trajectories import JointReference

if TYPE_CHECKING:
    from delta4_env.backends.base import Backend

DEG2 = (180.0 / math.pi) ** 2


class StepSignals(NamedTuple):
    """One control step as a reward sees it: the true tracking and synchronization errors'
    squared norms ``e2``, ``eps2`` (rad^2, summed over the four joints) and the applied action's
    ``a2`` (normalized units)."""

    e2: float
    eps2: float
    a2: float


def check_weight(name: str, value: Any) -> float:
    """A finite reward weight >= 0, else an :class:`ArgumentError` naming it."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ArgumentError(name, f"must be a finite number >= 0, got {value!r}")
    if value < 0:
        raise ArgumentError(name, f"must be >= 0, got {value!r}")
    return float(value)


def bounded(cost: Any) -> Any:
    """The reward of a step with ``cost`` x >= 0 (a float or an array): 1 / (1 + x), in (0, 1].

    ~1 - x for a small cost (a well-tracking step), ~0 for a failing one; NaN and inf cost
    (a diverged state) give 0. A terminated episode earns nothing from then on, so a step that
    survives always earns more than one that ends the episode.
    """
    r = 1.0 / (1.0 + cost)
    if isinstance(r, float):
        return r if r == r else 0.0  # NaN -> 0
    return np.nan_to_num(r, nan=0.0)


def cost_of(reward: Any) -> Any:
    """The inverse of :func:`bounded`: the cost x of a step that earned ``reward`` r =
    1 / (1 + x) (a float or an array); inf for r <= 0 (a failed step)."""
    if isinstance(reward, float | int):
        return 1.0 / reward - 1.0 if reward > 0 else math.inf
    r = np.asarray(reward, dtype=np.float64)
    return np.where(r > 0.0, 1.0 / np.where(r > 0.0, r, 1.0) - 1.0, math.inf)


class _Pose:
    """A platform pose as a backend shows it (for :meth:`Task.rewards`)."""

    def __init__(self, pose: np.ndarray) -> None:
        self._pose = pose

    def platform_pose(self) -> np.ndarray:
        return self._pose.copy()


class Task(abc.ABC):
    """One kind of episode: its reference, reward, end conditions and observation extras."""

    #: Registry name (the entry point's), e.g. "track".
    name: ClassVar[str]
    #: The base of this task's Gymnasium ids, e.g. "Delta4Track" (-> "Delta4Track-v1").
    env_id: ClassVar[str]
    #: Payload (kg) carried by default: added to the plant unless the env is given one.
    default_payload: ClassVar[float] = 0.0
    #: Number of values the task appends to the observation.
    extra_size: ClassVar[int] = 0

    def __init__(self, description: RobotDescription, dt: float) -> None:
        self.description = description
        self.dt = float(dt)
        self._reference: JointReference | None = None

    @classmethod
    def default_duration(cls) -> float | None:
        """Seconds of an episode with the default options (the registered ids'
        ``max_episode_steps``), or None when it is not known without building the task."""
        return None

    @property
    def reference(self) -> JointReference:
        """The current episode's joint reference (after :meth:`reset`)."""
        if self._reference is None:
            raise RuntimeError(f"task {self.name!r}: no episode yet, call reset()")
        return self._reference

    @property
    def label(self) -> str:
        """How results name this task's episodes."""
        return self.name

    @abc.abstractmethod
    def reset(self, rng: np.random.Generator) -> JointReference:
        """Draw the episode from ``rng`` and return its joint reference."""

    @abc.abstractmethod
    def reward(
        self, k: int, signals: StepSignals, backend: Backend
    ) -> tuple[float, dict[str, Any]]:
        """(reward in (0, 1], info entries) after control step ``k`` (1-based)."""

    def rewards(
        self, k: np.ndarray, signals: StepSignals, slots: Any, poses: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:meth:`reward` of a batch of robots (:mod:`delta4_env.vector.engine`): robot i after
        its step ``k[i]`` in the episode of ``slots[i]`` (a copy of this task), its platform at
        ``poses[i]``; ``signals`` of arrays. The default calls :meth:`reward` robot by robot; a
        task whose reward needs no episode state computes it in one vectorized expression."""
        out = np.zeros(len(k))
        for i, slot in enumerate(slots):
            one = StepSignals(float(signals.e2[i]), float(signals.eps2[i]), float(signals.a2[i]))
            out[i] = slot.reward(int(k[i]), one, _Pose(poses[i]))[0]
        return out, {}

    def termination_reason(self, k: int, backend: Backend) -> str | None:
        """A task's own end condition after step ``k``, or None (the default: none)."""
        return None

    def extra_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the observation's extras, :attr:`extra_size` each."""
        return np.zeros(0), np.zeros(0)

    def extras(self, k: int, backend: Backend) -> np.ndarray:
        """The observation's extras after step ``k`` (0 at reset), :attr:`extra_size` values."""
        return np.zeros(0)

    def path_points(self) -> np.ndarray:
        """Points (n, 3) to draw in a rendered frame: the reference path."""
        x = self.reference.x
        return x[:: max(1, len(x) // 200), :3]
