"""The residual learner's reward, written once for the single training stack
(:class:`agents.training.envs.TrainingReward`) and the batched one
(:class:`agents.vec_env.ResidualBatchVecEnv`): floats or arrays over envs, the same arithmetic.

Per agent step: ``-scale`` x the mean inner-step task cost (the x of the task's reward
r = 1 / (1 + x), :func:`delta4_env.tasks.base.cost_of`), clipped at ``-clip``; ``rate_weight``
x |r_t - r_(t-1)|^2 for the change of the residual between decisions; a termination costs the
worst return left, ``-clip / (1 - gamma)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class LearnerReward(NamedTuple):
    """The learner's reward terms (the YAML's reward_scale, reward_clip, gamma,
    residual_rate_weight)."""

    scale: float
    clip: float
    gamma: float
    rate_weight: float = 0.0

    @property
    def termination_penalty(self) -> float:
        return -self.clip / (1.0 - self.gamma)

    def of_cost(self, cost: Any, inner_steps: Any) -> Any:
        """-scale x cost / inner steps, clipped at -clip (-clip for an infinite cost)."""
        if isinstance(cost, float):
            n = max(1, int(inner_steps))
            return max(-self.scale * cost / n, -self.clip) if np.isfinite(cost) else -self.clip
        per = np.maximum(inner_steps, 1)
        with np.errstate(invalid="ignore"):
            r = np.maximum(-self.scale * cost / per, -self.clip)
        return np.where(np.isfinite(cost), r, -self.clip)

    def rate_cost(self, residual: np.ndarray, last: np.ndarray) -> Any:
        """rate_weight x |residual - last|^2 over the last axis (per env for a batch)."""
        change = np.sum(np.square(residual - last), axis=-1)
        return self.rate_weight * (float(change) if np.ndim(change) == 0 else change)
