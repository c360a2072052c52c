"""The residual agent's SB3 ``VecEnv`` on the analytic model's batched kernel, in one process.

:class:`ResidualBatchVecEnv` is ``n`` copies of the training stack of :mod:`agents.training.envs`
(``Monitor(TrainingReward(ResidualWrapper(Delta4TrackEnv(backend="analytic"))))``) stepped
together by one :class:`~delta4_env.vector.engine.EpisodeBatch`: per agent step, for each of the
``rate_divider`` (K) control periods, the base law computes all ``n`` robots in one call and

    applied = clip(base(obs_k) + alpha * r, -1, 1)          (delta4_env.control.mixing)

is stepped for every robot still running. The learner's reward is :class:`TrainingReward`'s
(``-scale`` x the mean inner-step task cost, clipped at ``-clip``, a termination costs
``-clip / (1 - gamma)``), the observation the scaled state of :mod:`agents.features`. SB3's
conventions: an ended episode is reset at once, ``infos[i]["terminal_observation"]`` and
``"TimeLimit.truncated"`` say how it ended, ``infos[i]["episode"]`` has its return, length and
time (as SB3's ``Monitor``). Env i with seed S equals the single-env stack reset with seed S
(``tests/test_vector_env.py``).

A checkpoint holds the whole batch (``checkpoint_state`` at index 0, a deep copy: the engine's
arrays, every generator, the base law's integrals and each episode's bookkeeping, as cloudpickle
bytes), so a resumed
run continues exactly where the uninterrupted one was, without a replay.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agents import features as feat
from agents.learner_reward import LearnerReward
from agents.residual_wrapper import check_alpha, check_rate_divider
from delta4_env.authority import Authority
from delta4_env.control.mixing import mix_batch, residual_offset
from delta4_env.description import RobotDescription
from delta4_env.disturbances import Disturbances
from delta4_env.tasks.base import Task, cost_of
from delta4_env.vector.engine import EpisodeBatch


class ResidualBatchVecEnv(VecEnv):
    """``n`` residual-training episodes of ``task`` on one batched analytic kernel (module
    docstring). ``base``: a batched policy (``predict(obs (n, 28), episode_start=mask)``, a
    :mod:`baselines` controller); ``reward``: ``(scale, clip, gamma, rate_weight)`` of
    :class:`agents.training.envs.TrainingReward`."""

    def __init__(
        self,
        n: int,
        task: Task,
        description: RobotDescription,
        disturbances: Disturbances | Sequence[Disturbances],
        authority: Authority,
        base: Any,
        *,
        alpha: float,
        rate_divider: int,
        features: Sequence[str],
        reward: tuple[float, float, float, float],
        control_dt: float = 1e-3,
    ) -> None:
        self.batch = EpisodeBatch(n, task, description, disturbances, authority, control_dt)
        self.base = base
        self.alpha = check_alpha(alpha)
        self.rate_divider = check_rate_divider(rate_divider)
        self.features = feat.ResidualFeatures(description, features)
        self.terms = LearnerReward(*(float(v) for v in reward))
        self.description = description
        self.dt = control_dt * self.rate_divider
        action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.render_mode = None
        super().__init__(n, self.features.observation_space, action_space)
        self._env_obs = np.zeros((n, self.batch.out[0].shape[1]), dtype=np.float32)
        self._fresh = np.ones(n, dtype=np.bool_)  # the base law's rows to reset
        self._last_residual = np.zeros((n, 4))
        self._has_last = np.zeros(n, dtype=np.bool_)
        self._ep_return = np.zeros(n)
        self._ep_length = np.zeros(n, dtype=np.int64)
        self._t0 = time.time()
        self._actions: np.ndarray | None = None

    # ---- episodes --------------------------------------------------------------------------
    def _start(self, rows: np.ndarray) -> None:
        seeds = [self._seeds[i] if self._seeds else None for i in rows]
        self._env_obs[rows] = self.batch.reset(rows, seeds)
        self._fresh[rows] = True
        self._has_last[rows] = False
        self._ep_return[rows] = 0.0
        self._ep_length[rows] = 0

    def reset(self) -> np.ndarray:
        """Reset every env (with the seeds of :meth:`seed`, once); returns their features."""
        self._start(np.arange(self.num_envs))
        self._reset_seeds()
        self._reset_options()
        return self.features(self._env_obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """One agent step of every env: K control periods of base + alpha * residual."""
        n = self.num_envs
        r = self._actions
        if r is None or r.shape != (n, 4):
            raise ValueError(f"actions must have shape ({n}, 4), got {getattr(r, 'shape', None)}")
        if not np.isfinite(r).all():
            raise ValueError("actions must be finite")
        residual = np.clip(r, -1.0, 1.0)
        offset = residual_offset(self.alpha, residual)
        cost = np.zeros(n)
        inner = np.zeros(n, dtype=np.int64)
        terminated = np.zeros(n, dtype=np.bool_)
        truncated = np.zeros(n, dtype=np.bool_)
        clipped = np.zeros(n, dtype=np.bool_)
        active = np.ones(n, dtype=np.bool_)
        reasons: dict[int, str] = {}
        for _ in range(self.rate_divider):
            base_action, _ = self.base.predict(self._env_obs, episode_start=self._fresh)
            self._fresh[:] = False
            applied, was_clipped = mix_batch(base_action, offset)
            clipped |= active & was_clipped
            res = self.batch.step(applied, active)
            go = res.stepped
            cost[go] += cost_of(res.reward[go])
            inner[go] += 1
            self._env_obs[go] = res.obs[go]
            terminated |= res.terminated
            truncated |= res.truncated
            reasons.update(res.reasons)
            active &= ~(res.terminated | res.truncated)
            if not active.any():
                break
        terms = self.terms
        learner = terms.of_cost(cost, inner)
        if terms.rate_weight:
            learner -= np.where(self._has_last, terms.rate_cost(residual, self._last_residual), 0.0)
            self._last_residual[:] = residual
            self._has_last[:] = True
        learner = np.where(terminated, terms.termination_penalty, learner)
        self._ep_return += learner
        self._ep_length += 1
        obs = self.features(self._env_obs)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"inner_steps": int(inner[i]), "applied_clipped": bool(clipped[i])} for i in range(n)
        ]
        ended = np.flatnonzero(done)
        for i in ended:
            info = infos[i]
            info["terminal_observation"] = obs[i].copy()
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            info["episode"] = {
                "r": round(float(self._ep_return[i]), 6),
                "l": int(self._ep_length[i]),
                "t": round(time.time() - self._t0, 6),
            }
            if i in reasons:
                info["termination_reason"] = reasons[int(i)]
        if len(ended):
            self._start(ended)
            obs[ended] = self.features(self._env_obs[ended])
        return obs, learner.astype(np.float32), done, infos

    # ---- checkpoints -------------------------------------------------------------------------
    def checkpoint_state(self) -> bytes:
        """The whole batch (engine, generators, base law, bookkeeping) as cloudpickle bytes (a
        task's trajectory may be a closure, which the standard pickle refuses)."""
        keep = (
            "batch",
            "base",
            "_env_obs",
            "_fresh",
            "_last_residual",
            "_has_last",
            "_ep_return",
            "_ep_length",
        )
        return cloudpickle.dumps({k: getattr(self, k) for k in keep})

    def restore(self, state: bytes) -> np.ndarray:
        """Put the batch back as :meth:`checkpoint_state` took it; returns the features."""
        for key, value in cloudpickle.loads(state).items():
            setattr(self, key, value)
        return self.features(self._env_obs)

    # ---- the rest of SB3's VecEnv API ---------------------------------------------------------
    def close(self) -> None:
        """Nothing to release (one in-process kernel)."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any):
        """``checkpoint_state``: the whole batch at index 0 (None for the others);
        ``restore``: a state of index 0 restores every env (returns env 0's features)."""
        rows = list(self._get_indices(indices))
        if method_name == "checkpoint_state":
            return [self.checkpoint_state() if i == 0 else None for i in rows]
        if method_name == "restore":  # env 0's state is the whole batch's; each row its own
            obs = self.restore(*args, **kwargs) if 0 in rows else None
            return [obs[0] if i == 0 else None for i in rows]
        return [getattr(self, method_name)(*args, **kwargs) for _ in rows]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
