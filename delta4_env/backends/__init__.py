"""Backends: the robot behind the environment, chosen by name (see :mod:`.registry`).

The contract is :class:`~delta4_env.backends.base.Backend`; :func:`make_backend` is the one
factory used by the env and the CLI.
"""

from __future__ import annotations

from delta4_env.backends.base import Backend, Episode, ExternalForce, PlantConfig
from delta4_env.backends.registry import BACKENDS, DEFAULT_BACKEND, make_backend, usage

__all__ = [
    "BACKENDS",
    "DEFAULT_BACKEND",
    "Backend",
    "Episode",
    "ExternalForce",
    "PlantConfig",
    "make_backend",
    "usage",
]
