"""Learned controllers: residual RL on top of the classical laws (stable-baselines3).

- :class:`ResidualWrapper`: the training env, applied = clip(base + alpha * residual, -1, 1);
- :class:`ResidualFeatures`: the residual's scaled observation;
- :class:`ResidualPolicy`: the deployable predictor (base + alpha * actor MLP in numpy),
  registered as ``residual`` by :mod:`agents.registration`;
- :func:`agents.training.train`: ``delta4 train`` (imports torch / stable-baselines3).
"""

from agents.config import DEFAULT_ALPHA, DEFAULT_RATE_DIVIDER, TrainConfig
from agents.features import ResidualFeatures
from agents.residual_policy import NumpyMLP, ResidualModelError, ResidualPolicy
from agents.residual_wrapper import ResidualWrapper

__all__ = [
    "DEFAULT_ALPHA",
    "DEFAULT_RATE_DIVIDER",
    "NumpyMLP",
    "ResidualFeatures",
    "ResidualModelError",
    "ResidualPolicy",
    "ResidualWrapper",
    "TrainConfig",
]
