"""Four decoupled rigid joints (a backend plugin): J_i q_i'' = tau_i - G_i(q) - tau_loss_i.

J_i is the diagonal of delta4's analytic mass matrix at the episode's start pose and G(q) its
gravity torque: a crude model of the robot, enough to show a backend joining through the
``delta4.backends`` entry point and the contract of delta4_env/backends/base.py.
"""

from __future__ import annotations

import numpy as np

from delta4_env import kinematics
from delta4_env.backends.analytic import gravity_torque, mass_matrix
from delta4_env.backends.base import Backend, Episode, PlantConfig
from delta4_env.friction import joint_loss_torque


class DecoupledJoints(Backend):
    name = "decoupled"
    simulated = True

    def __init__(
        self,
        plant: PlantConfig,
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(plant, control_dt, substeps, render_mode=render_mode)
        self._q = np.zeros(4)
        self._dq = np.zeros(4)
        self._inertia = np.ones(4)
        self._pose = np.asarray(plant.description.home_pose, dtype=float)

    def _reset(self, episode: Episode) -> None:
        self._q, self._dq = episode.q.copy(), episode.dq.copy()
        self._pose = episode.pose.copy()
        self._inertia = np.diag(mass_matrix(self.description, self._q, self._pose)).copy()

    def _step(self, tau: np.ndarray) -> None:
        h = self.control_dt / self.substeps
        for _ in range(self.substeps):
            self._pose, _ = kinematics.forward(self.description, self._q, self._pose)
            net = tau - gravity_torque(self.description, self._q, self._pose)
            net = net - joint_loss_torque(self._q, self._dq, self.plant.loss_parameters)
            self._dq = self._dq + h * net / self._inertia
            self._q = self._q + h * self._dq

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._q.copy(), self._dq.copy()
