"""The command safety layer, shared by the simulation and the hardware adapter.

Applied to every torque command before it reaches a backend (ros2_control's joint_limits in
spirit): non-finite commands are refused, torques saturate at the command path's full scale
(``drive.command_full_scale_torque``, where the MCU clamps; :mod:`delta4_env.authority`), and
torque that would push a joint further past a soft limit or further above the velocity limit is
removed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from delta4_env._kernels import (
    FLAG_POSITION,
    FLAG_TORQUE,
    FLAG_VELOCITY,
    STATUS_NONFINITE,
    limit_command,
)
from delta4_env.description import RobotDescription

__all__ = ["FLAG_POSITION", "FLAG_TORQUE", "FLAG_VELOCITY", "SafetyLimits"]


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Limits derived from a description: |tau| <= the command's full scale, soft joint band,
    |dq| <= max."""

    torque: float
    lower: float
    upper: float
    velocity: float

    @classmethod
    def from_description(
        cls,
        desc: RobotDescription,
        soft_margin: float = math.radians(2.0),
        torque_scale: float = 1.0,
        torque: float | None = None,
    ) -> SafetyLimits:
        """Soft limits ``soft_margin`` rad inside the hard ones; the torque limit ``torque``
        (default: the command's full scale) times ``torque_scale`` (for bring-up)."""
        if not 0.0 < torque_scale <= 1.0:
            raise ValueError(f"torque_scale must be in (0, 1], got {torque_scale!r}")
        full = desc.command_full_scale_torque if torque is None else torque
        return cls(
            torque=full * torque_scale,
            lower=desc.joint_lower + soft_margin,
            upper=desc.joint_upper - soft_margin,
            velocity=desc.max_joint_velocity,
        )

    def limit(self, tau: np.ndarray, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, int]:
        """(safe torque, flags bitfield). Raises ValueError on a non-finite or misshaped command.

        Saturates |tau| at ``torque``, zeroes torque that pushes a joint past a soft limit
        (positive torque increases q) or a joint already faster than ``velocity``.
        """
        tau = np.asarray(tau, dtype=np.float64)
        if tau.shape != (4,):
            raise ValueError(f"torque command must have shape (4,), got {tau.shape}")
        safe, flags = limit_command(tau, q, dq, self.torque, self.lower, self.upper, self.velocity)
        if flags == STATUS_NONFINITE:
            raise ValueError(f"torque command must be finite, got {tau.tolist()}")
        return safe, flags
