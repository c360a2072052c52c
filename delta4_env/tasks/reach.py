"""``Delta4Reach-v1``: point-to-point moves between random reachable targets, with a payload.

Each episode draws ``targets`` + 1 poses (x, y, z, theta) uniformly in a box of the workspace,
redrawn until the whole path is reachable within the joint limits, and moves between them along
straight lines with a minimum-jerk timing, s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, over
``move_time`` s, each followed by ``hold_time`` s at the target. The joint reference of the
path (IK eq 3 and its exact derivatives) is the observation's q_ref, so the paper's laws act on
this task unchanged. The platform carries ``payload`` kg (default 0.05).

Reward of a control step (docs/environment.md, "Rewards"): r = 1 / (1 + x) with

    x = w_position |p - p*|^2 / p_tol^2 + w_theta (theta - theta*)^2 / theta_tol^2
        + w_effort mean_j(a_j^2)

(p*, theta*) the target of the current move, (p, theta) the platform's true pose, and
``tolerance`` = (p_tol, theta_tol) = (2 mm, 2 deg): a pick-and-place tolerance (the paper's laws
on paper-rig end each move within about 1 mm and 1 deg). A step on target earns ~1, one far off
~0. ``info``: ``target`` (4,), ``target_index``, ``position_error_m``, ``theta_error_rad``,
``reached`` (within the tolerance) and the cost terms ``cost_position``, ``cost_theta``,
``cost_effort``.

Observation extras (4): the platform's offset from the current target, p* - p in mm and
theta* - theta in degrees (bounded by the workspace's extent).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.errors import ArgumentError, UnreachablePoseError
from delta4_env.tasks.base import StepSignals, Task, bounded, check_weight
from delta4_env.trajectories import Derivatives, JointReference, Trajectory, joint_reference

if TYPE_CHECKING:
    from delta4_env.backends.base import Backend

#: Default box the targets are drawn from: x, y, z (m) and theta (rad), (low, high) each.
WORKSPACE = ((-0.10, 0.10), (-0.10, 0.10), (-0.56, -0.44), (-0.3, 0.3))


def minimum_jerk_path(waypoints: np.ndarray, move_time: float, hold_time: float) -> Trajectory:
    """Straight segments between ``waypoints`` (m+1, 4), each a minimum-jerk move of
    ``move_time`` s followed by ``hold_time`` s at rest, with exact derivatives."""
    points = np.asarray(waypoints, dtype=float)
    segment = move_time + hold_time

    def f(t: np.ndarray) -> Derivatives:
        t = np.asarray(t, dtype=float)
        i = np.clip((t // segment).astype(int), 0, len(points) - 2)
        tau = np.clip((t - i * segment) / move_time, 0.0, 1.0)
        moving = ((t - i * segment) < move_time)[..., None]
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / move_time
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / move_time**2
        delta = points[i + 1] - points[i]
        x = points[i] + s[..., None] * delta
        return (
            x,
            np.where(moving, ds[..., None] * delta, 0.0),
            np.where(moving, dds[..., None] * delta, 0.0),
        )

    return Trajectory("reach", segment * (len(points) - 1), f, "minimum-jerk point-to-point")


class ReachTask(Task):
    """Reach ``targets`` random poses in turn, carrying a payload."""

    name: ClassVar[str] = "reach"
    env_id: ClassVar[str] = "Delta4Reach"
    default_payload: ClassVar[float] = 0.05
    extra_size: ClassVar[int] = 4

    def __init__(
        self,
        description: RobotDescription,
        dt: float,
        *,
        targets: int = 3,
        move_time: float = 1.0,
        hold_time: float = 0.5,
        workspace: tuple[tuple[float, float], ...] = WORKSPACE,
        position_weight: float = 1.0,
        theta_weight: float = 1.0,
        effort_weight: float = 0.0,
        tolerance: tuple[float, float] = (2e-3, math.radians(2.0)),
    ) -> None:
        super().__init__(description, dt)
        if isinstance(targets, bool) or not isinstance(targets, int) or not 1 <= targets <= 1000:
            raise ArgumentError("targets", f"must be an integer in 1..1000, got {targets!r}")
        for label, value in (("move_time", move_time), ("hold_time", hold_time)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ArgumentError(label, f"must be a number of seconds >= 0, got {value!r}")
        if move_time < 10 * dt:
            raise ArgumentError(
                "move_time", f"must be at least 10 control periods, got {move_time!r}"
            )
        box = np.asarray(workspace, dtype=float)
        if box.shape != (4, 2) or not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
            raise ArgumentError("workspace", f"must be 4 (low, high) pairs, got {workspace!r}")
        self.targets = targets
        self.move_time, self.hold_time = float(move_time), float(hold_time)
        self.workspace = box
        tol = np.asarray(tolerance, dtype=float)
        if tol.shape != (2,) or not np.all(np.isfinite(tol)) or np.any(tol <= 0):
            raise ArgumentError("tolerance", f"must be (metres, radians) > 0, got {tolerance!r}")
        self.tolerance = (float(tol[0]), float(tol[1]))
        self._w = (
            check_weight("position_weight", position_weight) / self.tolerance[0] ** 2,
            check_weight("theta_weight", theta_weight) / self.tolerance[1] ** 2,
            check_weight("effort_weight", effort_weight) / 4.0,
        )
        extent = box[:, 1] - box[:, 0]
        reach = np.array([*(extent[:3] * 1e3), math.degrees(extent[3])]) + 1.0
        self._extra_bounds = (-2.0 * reach, 2.0 * reach)
        self.segment_steps = round((self.move_time + self.hold_time) / dt)
        self.waypoints = np.zeros((targets + 1, 4))

    @classmethod
    def default_duration(cls) -> float:
        """3 moves of 1 s, each held 0.5 s: 4.5 s."""
        return 3 * (1.0 + 0.5)

    def reset(self, rng: np.random.Generator) -> JointReference:
        """Draw reachable waypoints (start and targets) and the episode's joint reference."""
        low, high = self.workspace[:, 0], self.workspace[:, 1]
        for _ in range(200):
            points = rng.uniform(low, high, size=(self.targets + 1, 4))
            path = minimum_jerk_path(points, self.move_time, self.hold_time)
            try:
                ref = joint_reference(self.description, path, path.period, self.dt)
            except UnreachablePoseError:
                continue
            self.waypoints = points
            self._goals = np.repeat(points[1:], self.segment_steps, axis=0)
            self._reference = ref
            return ref
        raise UnreachablePoseError(
            f"reach: no reachable path found in 200 draws from the workspace {self.workspace}"
        )

    def target(self, k: int) -> np.ndarray:
        """The target pose of the move that step ``k`` belongs to."""
        return self._goals[min(max(k - 1, 0), len(self._goals) - 1)]

    def reward(
        self, k: int, signals: StepSignals, backend: Backend
    ) -> tuple[float, dict[str, Any]]:
        goal = self.target(k)
        pose = backend.platform_pose()
        dp = pose[:3] - goal[:3]
        p2 = float(dp @ dp)
        dth = float(pose[3] - goal[3])
        w_pos, w_th, w_eff = self._w
        x_pos, x_th, x_eff = w_pos * p2, w_th * dth * dth, w_eff * signals.a2
        perr = math.sqrt(p2)
        return bounded(x_pos + x_th + x_eff), {
            "target": goal,
            "target_index": min((k - 1) // self.segment_steps, self.targets - 1),
            "position_error_m": perr,
            "theta_error_rad": dth,
            "reached": perr <= self.tolerance[0] and abs(dth) <= self.tolerance[1],
            "cost_position": x_pos,
            "cost_theta": x_th,
            "cost_effort": x_eff,
        }

    def extra_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._extra_bounds

    def extras(self, k: int, backend: Backend) -> np.ndarray:
        """p* - p (mm) and theta* - theta (deg) of the current move."""
        goal = self.target(k)
        pose = backend.platform_pose()
        return np.array(
            [*(1e3 * (goal[:3] - pose[:3])), math.degrees(goal[3] - pose[3])], dtype=np.float64
        )

    def path_points(self) -> np.ndarray:
        """The straight path between the waypoints."""
        return self.reference.x[:: max(1, len(self.reference.x) // 200), :3]
