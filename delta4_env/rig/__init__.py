"""The simulated rig from physical error sources (issue: calibrated on PID and SMC, predicting
SPID and SSMC). :mod:`.parameters`: the table of unknowns with sourced ranges; :mod:`.model`:
:class:`RigModel`, values and switches that become a description and a disturbance set."""

from delta4_env.rig.model import RigError, RigModel
from delta4_env.rig.parameters import BY_NAME, GROUPS, NOT_MODELLED, PARAMETERS, RigParameter

__all__ = [
    "BY_NAME",
    "GROUPS",
    "NOT_MODELLED",
    "PARAMETERS",
    "RigError",
    "RigModel",
    "RigParameter",
]
