"""A four-joint double integrator behind the emulator: no PyBullet, exact and fast.

J ddq = tau - b dq per joint (semi-implicit Euler). Used by the hardware tests and by
``delta4 hil --backend integrator``; it is not a model of the robot.
"""

from __future__ import annotations

import numpy as np

from delta4_env.backends.base import Backend, Episode, PlantConfig
from delta4_env.description import load
from delta4_env.errors import PhysicsError


class DoubleIntegratorBackend(Backend):
    name = "integrator"
    simulated = True

    def __init__(self, control_dt: float = 1e-3, inertia: float = 0.01, damping: float = 0.0):
        super().__init__(PlantConfig(load()), control_dt)
        if not inertia > 0.0 or not damping >= 0.0:
            raise ValueError("inertia must be > 0 and damping >= 0")
        self.inertia = float(inertia)
        self.damping = float(damping)
        self._q = np.zeros(4)
        self._dq = np.zeros(4)
        self.steps = 0
        self.last_tau = np.zeros(4)

    def _reset(self, episode: Episode) -> None:
        self._q = episode.q.copy()
        self._dq = episode.dq.copy()
        self.steps = 0

    def _step(self, tau: np.ndarray) -> None:
        self.last_tau = tau.copy()
        self._dq = self._dq + self.control_dt * (tau - self.damping * self._dq) / self.inertia
        self._q = self._q + self.control_dt * self._dq
        self.steps += 1
        if not (np.all(np.isfinite(self._q)) and np.all(np.isfinite(self._dq))):
            raise PhysicsError("double integrator diverged")

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._q.copy(), self._dq.copy()
