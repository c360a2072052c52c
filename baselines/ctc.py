"""Computed-torque control (CTC, the paper's refs [6]-[8]) on the analytic model of eq (5).

tau = M(q) (q_ddot_d + Kp e + Kd e_dot) + C(q, q_dot) q_dot + G(q),  e = q_d - q,

with M, C, G from :mod:`delta4_env.backends.analytic` (the lumped-rod model). The model can be
given a deliberate error (``model_error``: every mass of the model scaled by 1 + model_error) to
study what the paper says of CTC: it needs accurate dynamic parameters. For a fair comparison
the torque is sent through the same analog channel as the paper's laws: u = tau / tau_fs * 8 V
(+-8 V = +- ``command_full_scale_torque``), so CTC has the same authority.

Registered as ``ctc`` (entry point of the group ``delta4.controllers``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from baselines.controller import Controller, ErrorSignals, PlainErrors
from delta4_env import kinematics
from delta4_env.backends.analytic import inverse_dynamics
from delta4_env.description import RobotDescription
from delta4_env.errors import KinematicsError


class CTC(Controller):
    """Computed torque with PD outer loop: Kp = wn^2, Kd = 2 zeta wn (per joint, SI)."""

    name: ClassVar[str] = "ctc"
    display_name: ClassVar[str] = "CTC"
    law_state_keys: ClassVar[tuple[str, ...]] = ("pose",)

    def __init__(
        self,
        *,
        dt: float = 1e-3,
        description: RobotDescription | None = None,
        natural_frequency: float = 150.0,
        damping: float = 1.0,
        model_error: float = 0.0,
        action_torque: float | None = None,
    ) -> None:
        super().__init__(PlainErrors(), dt=dt, description=description, action_torque=action_torque)
        for label, value in (("natural_frequency", natural_frequency), ("damping", damping)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"CTC {label} must be > 0, got {value!r}")
        if not (math.isfinite(model_error) and model_error > -1.0):
            raise ValueError(f"CTC model_error must be > -1, got {model_error!r}")
        self.kp = natural_frequency**2
        self.kd = 2.0 * damping * natural_frequency
        self.model_error = float(model_error)
        d = self.description
        scale = 1.0 + self.model_error
        self.model = (
            d.with_changes(
                upper_arm_mass=d.upper_arm_mass * scale,
                rod_mass=d.rod_mass * scale,
                platform_half_mass=d.platform_half_mass * scale,
                payload_mass=d.payload_mass * scale,
                rotor_inertia=d.rotor_inertia * scale,
            )
            if self.model_error
            else d
        )
        self._volts_per_nm = d.command_full_scale_volts / d.command_full_scale_torque

    def _law(
        self, sig: ErrorSignals, ddq_d: np.ndarray, dt: float, state: Mapping[str, np.ndarray]
    ):
        raise NotImplementedError  # CTC needs q and q_dot: see _advance

    def _advance(self, arrays, dt: float, state: Mapping[str, np.ndarray]):
        q, dq, q_ref, dq_ref, ddq_ref = arrays
        pose = state["pose"].copy()
        fresh = ~pose.any(axis=1)
        pose[fresh] = np.asarray(self.model.home_pose)
        try:
            pose, _ = kinematics.forward(self.model, q, pose)
        except KinematicsError as exc:
            raise ValueError(
                f"CTC: no platform pose for the measured joint angles ({exc})"
            ) from None
        a = ddq_ref + self.kp * (q_ref - q) + self.kd * (dq_ref - dq)
        tau = inverse_dynamics(self.model, q, dq, a, pose)
        return tau * self._volts_per_nm, {"pose": pose}
