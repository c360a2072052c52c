"""SB3 policies whose actor sees only part of the observation (asymmetric actor-critic).

The critic of SAC/TD3 sees the whole residual observation (errors and reference), so its
Q-values are those of a (nearly) Markov state; the actor sees only ``actor_indices`` of it
(default in :mod:`agents.training`: the reference q_ref, dq_ref, ddq_ref). The learned residual
is then a feed-forward of the reference: it cannot feed the encoder's quantization noise back
into the torque (which, with the errors in the actor's input, raised the synchronization error;
docs/residual-rl.md). The actor's features extractor is a fixed column selection without
parameters, so the exported numpy MLP just takes the selected features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import Actor as TD3Actor
from stable_baselines3.td3.policies import TD3Policy


class SelectFeatures(BaseFeaturesExtractor):
    """Columns ``indices`` of a flat Box observation."""

    def __init__(self, observation_space: gym.spaces.Box, indices: Sequence[int]) -> None:
        indices = [int(i) for i in indices]
        size = int(observation_space.shape[0])
        if not indices or any(not 0 <= i < size for i in indices):
            raise ValueError(f"actor_indices must be within 0..{size - 1}, got {indices}")
        super().__init__(observation_space, features_dim=len(indices))
        self.register_buffer("index", th.as_tensor(indices, dtype=th.long), persistent=False)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return observations.flatten(1).index_select(1, self.index)


class _PartialActor:
    actor_indices: list[int] | None

    def _actor_extractor(self) -> SelectFeatures | None:
        if self.actor_indices is None:
            return None
        return SelectFeatures(self.observation_space, self.actor_indices)  # type: ignore[attr-defined]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data["actor_indices"] = self.actor_indices
        return data


class PartialSACPolicy(_PartialActor, SACPolicy):
    """SAC policy; the actor sees ``actor_indices`` of the observation, the critics all of it."""

    def __init__(self, *args: Any, actor_indices: Sequence[int] | None = None, **kwargs: Any):
        self.actor_indices = None if actor_indices is None else [int(i) for i in actor_indices]
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> SACActor:
        extractor = self._actor_extractor()
        if extractor is None:
            return super().make_actor(features_extractor)
        kwargs = self._update_features_extractor(self.actor_kwargs, extractor)
        return SACActor(**kwargs).to(self.device)


class PartialTD3Policy(_PartialActor, TD3Policy):
    """TD3 policy; the actor sees ``actor_indices`` of the observation, the critics all of it."""

    def __init__(self, *args: Any, actor_indices: Sequence[int] | None = None, **kwargs: Any):
        self.actor_indices = None if actor_indices is None else [int(i) for i in actor_indices]
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> TD3Actor:
        extractor = self._actor_extractor()
        if extractor is None:
            return super().make_actor(features_extractor)
        kwargs = self._update_features_extractor(self.actor_kwargs, extractor)
        return TD3Actor(**kwargs).to(self.device)
