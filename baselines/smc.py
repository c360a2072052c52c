"""SMC (eqs 14-20) and SSMC (eqs 25-31), re-derived for e = q_d - q.

The paper's section 4.3 uses e_p = q - q_d = -e, so its s_p = -s and every sign of eqs 14-20
and 25-31 flips when written in our e (marked "sign flipped" below). Plant eq 6: q_ddot + d = u.

SMC, x = e, ff = 0; SSMC, x = e* (eq 10), x_dot = e*_dot (eq 11), ff = beta delta e_dot:

    s     = lambda x + x_dot                                    (eq 14 / eq 25; s = -s_p)
    s_dot = lambda x_dot + q_ddot_d + ff - u + d                (eq 16 / eq 27, sign flipped)
    u     = lambda x_dot + q_ddot_d + ff + k s + eta sw(s)      (eq 20 / eq 31, sign flipped)

so that s_dot = -k s - eta sw(s) + d (eq 21 / eq 32) and V = s^T s / 2 has
V_dot <= -s^T k s when eta >= |d| (eqs 22-24 / 33-35). sw = sign (the paper), or
sat(s / phi) with ``boundary_layer=phi`` (phi in the units of s).

Units: x in degrees, u in volts. The derivation is done in tau = t / T, T the derivative
time unit: one control period dt under ``derivative_time_unit="sample"`` (default, the Table 1
reading) or 1 s. Hence x_dot -> x_dot * T, q_ddot_d -> q_ddot_d * T^2, ff -> ff * T^2
(beta -> beta * T consistently, see :mod:`baselines.coupling`). With Table 1 and T = 1 ms,
u = k lambda e + (lambda + k) T e_dot + ... ~ 54 e + 0.27 e_dot (e_dot in deg/s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from baselines.controller import Controller, ErrorSignals, TimeUnit
from baselines.coupling import error_source_for
from baselines.gains import SMCGains, SSMCGains, resolve
from baselines.kernels import SMC_LAW, sliding_surface, smc_law
from delta4_env.description import RobotDescription


class SMC(Controller):
    """Eqs 14-20 in e = q_d - q; no state.

    ``boundary_layer``: None for the paper's sign(s), or phi > 0 for sat(s / phi).
    ``gains`` defaults to Table 1's; keyword ``overrides`` replace single gains (lam, k, eta).
    """

    name: ClassVar[str] = "smc"
    display_name: ClassVar[str] = "SMC"
    gains_type: ClassVar[type[SMCGains]] = SMCGains

    def __init__(
        self,
        gains: SMCGains | None = None,
        *,
        dt: float = 1e-3,
        description: RobotDescription | None = None,
        derivative_time_unit: TimeUnit = "sample",
        boundary_layer: float | None = None,
        action_torque: float | None = None,
        **overrides: Any,
    ) -> None:
        self.gains = resolve(self.gains_type, self.name, gains, overrides, type(self).__name__)
        if boundary_layer is not None:
            ok = isinstance(boundary_layer, int | float) and not isinstance(boundary_layer, bool)
            if not ok or not (math.isfinite(boundary_layer) and boundary_layer > 0):
                raise ValueError(f"boundary_layer must be None or > 0, got {boundary_layer!r}")
            boundary_layer = float(boundary_layer)
        self.boundary_layer = boundary_layer
        self._lam = self.gains.array("lam")
        self._k = self.gains.array("k")
        self._eta = self.gains.array("eta")
        super().__init__(
            error_source_for(self.gains),
            dt=dt,
            description=description,
            derivative_time_unit=derivative_time_unit,
            action_torque=action_torque,
        )

    def sliding_variable(self, sig: ErrorSignals) -> np.ndarray:
        """s = lambda x + x_dot T (eq 14 / eq 25, sign flipped: s = -s_p), deg per time unit."""
        return sliding_surface(sig.e, sig.de, self._lam, self.time_unit)

    def _law(
        self, sig: ErrorSignals, ddq_d: np.ndarray, dt: float, state: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        # eqs 17-20 / 28-31, signs flipped for e = q_d - q: baselines.kernels.smc_law
        u = smc_law(
            sig.e,
            sig.de,
            sig.dde_ff,
            ddq_d,
            self._lam,
            self._k,
            self._eta,
            self.time_unit,
            self.boundary_layer or 0.0,
        )
        return u, {}

    def _kernel_spec(self) -> tuple:
        return (SMC_LAW, self._lam, self._k, self._eta, self.boundary_layer or 0.0)


class SSMC(SMC):
    """Eqs 25-31: the SMC law on e*, e*_dot with ff = beta delta e_dot (eqs 10-11, 27).

    State ``"sync_integral"`` = int(delta e) dt (deg*s).
    """

    name: ClassVar[str] = "ssmc"
    display_name: ClassVar[str] = "SSMC"
    gains_type: ClassVar[type[SMCGains]] = SSMCGains
