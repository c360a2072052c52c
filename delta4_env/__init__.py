"""delta4_env: a 4-DOF parallel robot (Par4/Quattro) as Gymnasium environments.

Importing it registers the Gymnasium ids of every registered task (entry points of the group
``delta4.tasks``) on every simulated backend at two agent rates (:mod:`delta4_env.registration`):
``Delta4Track-v1`` (the paper's trajectory tracking), ``Delta4Reach-v1`` (point-to-point moves
with a payload), ``Delta4Track-MuJoCo-100Hz-v1``, ..., all served by
:class:`delta4_env.env.Delta4Env`:

>>> import gymnasium as gym
>>> env = gym.make("delta4_env:Delta4Track-v1")  # doctest: +SKIP
"""

from __future__ import annotations

import logging

from delta4_env.registration import register_all

logging.getLogger(__name__).addHandler(logging.NullHandler())

#: The Gymnasium ids of every registered task (tests parametrize over it).
ENV_IDS = register_all()

__version__ = "0.1.0"
__all__ = ["ENV_IDS", "__version__"]
