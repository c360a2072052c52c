"""delta4_env: a closed-chain PyBullet model of a 4-DOF parallel robot as a Gymnasium env.

Importing it registers ``Delta4Track-v0``:

>>> import gymnasium as gym
>>> env = gym.make("delta4_env:Delta4Track-v0")  # doctest: +SKIP
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = ("Delta4Track-v0",)

if "Delta4Track-v0" not in gym.registry:
    gym.register(id="Delta4Track-v0", entry_point="delta4_env.env:Delta4TrackEnv")

__version__ = "0.1.0"
__all__ = ["ENV_IDS", "__version__"]
