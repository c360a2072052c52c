"""The paper's four classical controllers as policies: PID (eq 12), SPID (eq 13),
SMC (eqs 14-20) and SSMC (eqs 25-31).

Project conventions: e = q_d - q; errors in degrees, u in volts (+-8 V = +- rated torque, 1.3 N*m);
integral gains per second; SMC/SSMC derivatives per control period (see
:mod:`baselines.controller`). ``make(name)`` builds one with Table 1's gains; every controller
has ``compute`` (SI in, volts out) and the stable-baselines3 ``predict``.
"""

from baselines.controller import (
    Controller,
    ErrorSignals,
    ErrorSource,
    PlainErrors,
    Policy,
    u_to_action,
)
from baselines.coupling import DELTA, RHO, CrossCoupledErrors, H, P
from baselines.gains import GainsError, PIDGains, SMCGains, SPIDGains, SSMCGains, table1
from baselines.pid import PID, SPID
from baselines.registry import (
    CONTROLLERS,
    display_name,
    for_env,
    make,
    make_from_spec,
    names,
    register,
)
from baselines.smc import SMC, SSMC

__all__ = [
    "CONTROLLERS",
    "DELTA",
    "PID",
    "RHO",
    "SMC",
    "SPID",
    "SSMC",
    "Controller",
    "CrossCoupledErrors",
    "ErrorSignals",
    "ErrorSource",
    "GainsError",
    "H",
    "P",
    "PIDGains",
    "PlainErrors",
    "Policy",
    "SMCGains",
    "SPIDGains",
    "SSMCGains",
    "display_name",
    "for_env",
    "make",
    "make_from_spec",
    "names",
    "register",
    "table1",
    "u_to_action",
]
