"""PID (eq 12) and SPID (eq 13): one PID law, applied to e or to the cross-coupling error e*.

Convention: e = q_d - q (section 3.3, the paper's own sign for these laws), in degrees;
u in volts. With T the derivative time unit (1 s by default, or the control period dt under
``derivative_time_unit="sample"``):

    I <- I + x dt                            (rectangle rule, updated before use; deg*s)
    u = Kp x + KI I + KD (x_dot T)           (eq 12 with x = e; eq 13 with x = e*)

SPID's x = e*, x_dot = e*_dot come from :class:`baselines.coupling.CrossCoupledErrors`
(eqs 10-11); the PID law itself is not repeated.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from baselines.controller import Controller, ErrorSignals, TimeUnit
from baselines.coupling import error_source_for
from baselines.gains import PIDGains, SPIDGains, resolve
from baselines.kernels import PID_LAW, pid_law
from delta4_env.description import RobotDescription


class PID(Controller):
    """Eq 12: u = Kp e + KI int(e) dt + KD e_dot. State ``"integral"`` = int(e) dt (deg*s).

    ``gains`` defaults to Table 1's; keyword ``overrides`` replace single gains (kp, ki, kd);
    any other keyword is a TypeError.
    """

    name: ClassVar[str] = "pid"
    display_name: ClassVar[str] = "PID"
    gains_type: ClassVar[type[PIDGains]] = PIDGains
    law_state_keys: ClassVar[tuple[str, ...]] = ("integral",)

    def __init__(
        self,
        gains: PIDGains | None = None,
        *,
        dt: float = 1e-3,
        description: RobotDescription | None = None,
        derivative_time_unit: TimeUnit = "second",
        action_torque: float | None = None,
        **overrides: Any,
    ) -> None:
        self.gains = resolve(self.gains_type, self.name, gains, overrides, type(self).__name__)
        self._kp = self.gains.array("kp")
        self._ki = self.gains.array("ki")
        self._kd = self.gains.array("kd")
        super().__init__(
            error_source_for(self.gains),
            dt=dt,
            description=description,
            derivative_time_unit=derivative_time_unit,
            action_torque=action_torque,
        )

    def _law(
        self, sig: ErrorSignals, ddq_d: np.ndarray, dt: float, state: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        u, integral = pid_law(  # eqs 12, 13; int_0^t x dt by the rectangle rule
            sig.e, sig.de, state["integral"], dt, self._kp, self._ki, self._kd, self.time_unit
        )
        return u, {"integral": integral}

    def _kernel_spec(self) -> tuple:
        return (PID_LAW, self._kp, self._ki, self._kd, 0.0)


class SPID(PID):
    """Eq 13: the PID law on e*, e*_dot (eqs 10-11). Extra state ``"sync_integral"``."""

    name: ClassVar[str] = "spid"
    display_name: ClassVar[str] = "SPID"
    gains_type: ClassVar[type[PIDGains]] = SPIDGains
