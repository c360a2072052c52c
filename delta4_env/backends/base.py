"""The backend slot: what the environment needs from a robot, simulated or real.

The environment, the controllers, the residual wrapper and the CLI talk to a robot only through
:class:`Backend`. Implementations: ``pybullet`` (closed-chain PyBullet model), ``analytic``
(joint-space rigid-body model, eq 5) and ``serial:PORT`` (the MCU over a serial link).

A backend applies joint torques (N*m) for one control period and reports the joint state
(rad, rad/s). It owns the *plant*: friction, model error and external forces live inside it,
so a real robot brings its own. Sensor and actuator disturbances are applied by the env.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import os

import numpy as np

from delta4_env._kernels import joint_loss_torque
from delta4_env.description import RobotDescription


@dataclasses.dataclass(frozen=True)
class ExternalForce:
    """A constant force (N, world frame) on the platform centre, on during [t_on, t_off) s."""

    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    t_on: float = 0.0
    t_off: float = float("inf")

    def at(self, t: float) -> np.ndarray | None:
        """The force vector at time t, or None when it is off or zero."""
        if self.t_on <= t < self.t_off and any(self.force):
            return np.asarray(self.force, dtype=float)
        return None


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """The simulated robot's truth: its description (model errors already applied), joint
    friction tau_f = coulomb * tanh(dq / v_s) + viscous * dq (eq 5's tau_f), an external force."""

    description: RobotDescription
    coulomb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    viscous: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    stribeck_velocity: float = 0.002  # rad/s, smoothing of sign(dq) in the Coulomb term
    ripple_amplitude: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # N*m
    ripple_periods: int = 0  # torque-ripple (cogging) periods per motor revolution
    ripple_phase: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # rad
    external_force: ExternalForce = ExternalForce()

    @property
    def has_friction(self) -> bool:
        """True when the plant adds any joint torque of its own (friction or ripple)."""
        return any(self.coulomb) or any(self.viscous) or any(self.ripple_amplitude)

    @functools.cached_property
    def _loss_args(self) -> tuple:
        return (
            np.asarray(self.coulomb, dtype=float),
            np.asarray(self.viscous, dtype=float),
            float(self.stribeck_velocity),
            np.asarray(self.ripple_amplitude, dtype=float),
            float(self.ripple_periods),
            np.asarray(self.ripple_phase, dtype=float),
        )

    def friction_torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Joint torque the plant loses (N*m): eq (5)'s tau_f, coulomb * tanh(dq / v_s) +
        viscous * dq, plus the drives' torque ripple A_i sin(N q_i + phi_i) (cogging)."""
        return joint_loss_torque(
            np.asarray(q, dtype=float), np.asarray(dq, dtype=float), *self._loss_args
        )


def display_available() -> bool:
    """True when a window can be opened (render_mode 'human')."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class Backend(abc.ABC):
    """One robot: reset to a joint state, apply torques for one control period, read back."""

    #: Registered name, e.g. "pybullet".
    name: str = "abstract"
    #: True for a simulator (reset places the robot anywhere, bit-for-bit repeatable).
    simulated: bool = True

    def __init__(self, control_dt: float) -> None:
        if not control_dt > 0.0:
            raise ValueError(f"control_dt must be > 0 s, got {control_dt!r}")
        self.control_dt = float(control_dt)

    @abc.abstractmethod
    def reset(self, q: np.ndarray, dq: np.ndarray, pose: np.ndarray) -> None:
        """Place the robot at joint state (q, dq) with platform pose ``pose`` (x, y, z, theta)."""

    @abc.abstractmethod
    def step(self, tau: np.ndarray) -> None:
        """Apply joint torques ``tau`` (4,) N*m, held for one control period."""

    @abc.abstractmethod
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (q, dq), each (4,) float64, rad and rad/s. Fresh arrays each call."""

    def closure_error(self) -> float | None:
        """Largest loop-closure gap (m) at the true geometric points, or None if not modelled."""
        return None

    def render(self, width: int, height: int, path_points: np.ndarray | None) -> np.ndarray:
        """An RGB image (height, width, 3) uint8 of the robot, with the reference path drawn."""
        raise NotImplementedError(f"backend {self.name!r} cannot render")

    def open_viewer(self, path_points: np.ndarray | None) -> None:
        """Open an interactive window (render_mode 'human')."""
        raise NotImplementedError(f"backend {self.name!r} has no viewer")

    def close(self) -> None:
        """Release resources; calling it twice is a no-op."""
