"""The training environments: the residual wrapper around a delta4 env, the learner's reward,
the replay log a checkpoint keeps, and the vectorized envs SB3 steps."""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from agents.config import TrainConfig
from agents.residual_wrapper import ResidualWrapper


class TrainingReward(gym.Wrapper):
    """The learner's reward: ``-scale`` x the mean inner-step cost of the task, clipped at
    ``-clip``; a termination (joint limit, broken loop) costs the worst return left,
    ``-clip / (1-gamma)``. The cost of a step is the x of the task's reward r = 1 / (1 + x)
    (docs/environment.md): for tracking, mean_j e_j^2 + mean_j eps_j^2 in deg^2 (band 1 deg),
    the residual's quadratic objective, which the bounded env reward would flatten.

    ``rate_weight`` > 0 also charges ``rate_weight * |r_t - r_{t-1}|^2`` for the change of the
    residual between decisions: a residual that follows sensor noise (the encoder's
    quantization) adds torque chatter that raises the synchronization error, a smooth one
    (feed-forward-like) is free. The env reward (deg^2, summed over the held steps) stays in
    ``info["env_reward"]``.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: float,
        clip: float,
        gamma: float,
        per_step: int,
        rate_weight: float = 0.0,
    ):
        super().__init__(env)
        self.scale, self.clip, self.per_step = float(scale), float(clip), int(per_step)
        self.rate_weight = float(rate_weight)
        self.termination_penalty = -self.clip / (1.0 - gamma)
        self._last: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        self._last = None
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["env_reward"] = reward
        n = max(1, int(info.get("inner_steps", self.per_step)))
        cost = float(info.get("inner_cost", math.inf))
        r = max(-self.scale * cost / n, -self.clip) if math.isfinite(cost) else -self.clip
        residual = info.get("residual")
        if self.rate_weight and residual is not None:
            if self._last is not None:
                r -= self.rate_weight * float(np.sum(np.square(residual - self._last)))
            self._last = np.array(residual, dtype=np.float64)
        if terminated:
            r = self.termination_penalty
        return obs, r, terminated, truncated, info


class Replayable(gym.Wrapper):
    """Keeps what puts a *fresh* copy of the env stack below into this one's state: the seed,
    options and RNG state of the last reset and every action since (one episode at most).

    A checkpoint stores :meth:`checkpoint_state` of each training env (in its worker process
    for a SubprocVecEnv); on resume :meth:`restore` resets a new stack the same way and replays
    the actions: the simulated backends are bit-for-bit repeatable from a reset, so the robot,
    the base controller's state, the held residual and the reward's memory are what they were.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._log: dict[str, Any] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        rng = getattr(self.env.unwrapped, "_np_random", None)
        self._log = {
            "seed": seed,
            "options": copy.deepcopy(options),
            "rng": copy.deepcopy(rng),
            "actions": [],
        }
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        if self._log is not None:
            self._log["actions"].append(np.array(action, dtype=np.float32, copy=True))
        return self.env.step(action)

    def checkpoint_state(self) -> dict[str, Any] | None:
        """The replay log (picklable), or None before the first reset."""
        if self._log is None:
            return None
        actions = self._log["actions"]
        return {
            **{k: copy.deepcopy(v) for k, v in self._log.items() if k != "actions"},
            "actions": np.stack(actions) if actions else np.zeros((0, 4), np.float32),
        }

    def restore(self, state: dict[str, Any]) -> np.ndarray:
        """Reset as logged, replay the logged actions; returns the last observation."""
        core = self.env.unwrapped
        if state["rng"] is not None:
            core._np_random = copy.deepcopy(state["rng"])
        obs, _ = self.env.reset(seed=state["seed"], options=copy.deepcopy(state["options"]))
        self._log = {
            "seed": state["seed"],
            "options": copy.deepcopy(state["options"]),
            "rng": copy.deepcopy(state["rng"]),
            "actions": [],
        }
        for action in state["actions"]:
            obs, _, terminated, truncated, _ = self.step(action)
            if terminated or truncated:
                raise RuntimeError("the replayed episode ended early: the env is not repeatable")
        return obs


def gamma_for(config: TrainConfig, hyper: dict[str, Any], control_dt: float = 1e-3) -> float:
    """``gamma`` of the YAML, else exp(-agent_dt / horizon_s)."""
    if "gamma" in hyper:
        return float(hyper["gamma"])
    horizon = float(hyper.get("horizon_s", 0.2))
    return math.exp(-config.rate_divider * control_dt / horizon)


def reward_weights(hyper: dict[str, Any]) -> dict[str, float]:
    """The env's reward weights for training (YAML ``tracking_weight``, ``sync_weight``)."""
    return {
        "tracking": float(hyper.get("tracking_weight", 1.0)),
        "sync": float(hyper.get("sync_weight", 1.0)),
        "effort": 0.0,
    }


def make_inner_env(config: TrainConfig, rank: int) -> gym.Env:
    """The Delta4Track env one training process steps (a pool of trajectories when
    ``random_trajectories`` > 0: the task draws one per episode)."""
    from delta4_env.env import Delta4TrackEnv

    kwargs = {
        "backend": config.backend,
        "disturbance": config.disturbance,
        "duration": config.duration,
        "description": config.description,
        "reward_weights": reward_weights(config.hyperparameters),
    }
    if config.random_trajectories <= 0.0:
        return Delta4TrackEnv(trajectory=config.trajectory, **kwargs)
    from agents.trajectories import random_trajectory
    from delta4_env.description import load

    rng = np.random.default_rng([config.seed, rank, 7])
    pool = [random_trajectory(rng, load(config.description)) for _ in range(config.random_pool)]
    p = config.random_trajectories
    weights = [1.0 - p] + [p / len(pool)] * len(pool)
    return Delta4TrackEnv(trajectory=[config.trajectory, *pool], weights=weights, **kwargs)


def make_env_fn(config: TrainConfig, hyper: dict[str, Any], rank: int) -> Callable[[], gym.Env]:
    gamma = gamma_for(config, hyper)

    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        env = ResidualWrapper(
            make_inner_env(config, rank),
            base=config.base,
            alpha=config.alpha,
            rate_divider=config.rate_divider,
            features=config.observation_groups(),
        )
        env = TrainingReward(
            env,
            hyper.get("reward_scale", 40.0),
            hyper.get("reward_clip", 20.0),
            gamma,
            config.rate_divider,
            hyper.get("residual_rate_weight", 0.0),
        )
        return Replayable(Monitor(env))

    return make


def make_vec_env(config: TrainConfig, hyper: dict[str, Any]) -> Any:
    """SubprocVecEnv over ``n_envs`` processes (DummyVecEnv for 1), optionally VecCheckNan."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecCheckNan

    n = config.n_envs or os.cpu_count() or 1
    fns = [make_env_fn(config, hyper, rank) for rank in range(n)]
    venv = DummyVecEnv(fns) if n == 1 else SubprocVecEnv(fns)
    if config.check_nan:
        venv = VecCheckNan(venv, raise_exception=True)
    return venv
