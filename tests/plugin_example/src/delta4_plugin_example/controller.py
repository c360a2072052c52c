"""A joint PD with gravity feed-forward from delta4's analytic model (a controller plugin)."""

from __future__ import annotations

from typing import Any

import numpy as np

from delta4_env import kinematics, observation
from delta4_env.backends.analytic import gravity_torque
from delta4_env.description import RobotDescription, load


class GravityPD:
    """tau = G(q) + kp (q_ref - q) + kd (dq_ref - dq), as the env's normalized action."""

    display_name = "Gravity PD (plugin)"

    def __init__(
        self,
        dt: float = 1e-3,
        description: RobotDescription | None = None,
        kp: float = 60.0,
        kd: float = 1.2,
    ) -> None:
        self.dt = dt
        self.description = load() if description is None else description
        self.kp, self.kd = float(kp), float(kd)
        self._pose = np.asarray(self.description.home_pose, dtype=float)

    def reset(self) -> None:
        self._pose = np.asarray(self.description.home_pose, dtype=float)

    def predict(
        self,
        observation_: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = observation.split(observation_)
        q, dq = obs["q"], obs["dq"]
        self._pose, _ = kinematics.forward(self.description, q, self._pose)
        tau = gravity_torque(self.description, q, self._pose)
        tau = tau + self.kp * (obs["q_ref"] - q) + self.kd * (obs["dq_ref"] - dq)
        # an action of 1 commands the rig's authority, the drives' command full scale
        action = np.clip(tau / self.description.command_full_scale_torque, -1.0, 1.0)
        return action.astype(np.float32), state
