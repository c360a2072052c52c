"""A native Gymnasium vector env of delta4 on the analytic model's batched kernel.

``gymnasium.make_vec("delta4_env:Delta4Track-Analytic-v1", num_envs=N,
vectorization_mode="vector_entry_point")`` (or any delta4 id with ``backend="analytic"``)
returns a :class:`Delta4VectorEnv`: N episodes stepped by one :class:`~delta4_env.vector.
engine.EpisodeBatch`, with Gymnasium >= 1.0 semantics:

- ``metadata["autoreset_mode"]`` is ``NEXT_STEP``: the step after an episode's end resets that
  env (its action is ignored, its reward 0, its ``terminated``/``truncated`` False);
- ``reset(seed=S)`` seeds env i with ``S + i`` (a list: one seed each), as Gymnasium's own
  vector envs do; ``reset(options={"reset_mask": mask})`` resets only the masked envs;
- ``info`` holds arrays with their ``_name`` masks (``tracking_error``, ``sync_error``,
  ``torque``, ``action_clipped``, ``termination_reason``).

Env i of a batch equals ``gymnasium.make`` of the same id with the same seed, bit for bit
(``tests/test_vector_env.py``). The PyBullet and MuJoCo backends have no vector path (each
robot is its own engine): ``vectorization_mode="sync"`` or ``"async"`` steps them.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from delta4_env import description as description_mod
from delta4_env import observation, presets
from delta4_env.authority import DEFAULT_AUTHORITY
from delta4_env.authority import authority as authority_named
from delta4_env.backends import DEFAULT_BACKEND
from delta4_env.checks import check_int, check_number
from delta4_env.description import RobotDescription
from delta4_env.env import MAX_PAYLOAD_KG
from delta4_env.errors import ArgumentError
from delta4_env.tasks import DEFAULT_TASK, Task, make_task
from delta4_env.vector.engine import EpisodeBatch

#: Backends with a vector path (one batched kernel for every robot).
VECTOR_BACKENDS = ("analytic",)


class Delta4VectorEnv(gym.vector.VectorEnv):
    """``num_envs`` episodes of a delta4 task on the analytic model (module docstring); the
    options are :class:`delta4_env.env.Delta4Env`'s."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        task: str | Task = DEFAULT_TASK,
        *,
        backend: str = DEFAULT_BACKEND,
        frame_skip: int = 1,
        control_hz: float = 1000.0,
        disturbance: Any = presets.DEFAULT_PRESET,
        fault: Any = None,
        payload: float | None = None,
        description: RobotDescription | str | None = None,
        authority: Any = DEFAULT_AUTHORITY,
        max_closure_error: float = 2e-3,
        max_episode_steps: int | None = None,
        integrator: str = "euler",
        render_mode: str | None = None,
        **task_options: Any,
    ) -> None:
        self.num_envs = check_int(num_envs, "num_envs", 1, 1_000_000)
        if backend not in VECTOR_BACKENDS:
            raise ArgumentError(
                "backend",
                f"{backend!r} has no vector path (one engine per robot): use "
                f"vectorization_mode='sync' or 'async' for it, or one of {VECTOR_BACKENDS}",
            )
        if render_mode is not None:
            raise ArgumentError("render_mode", "the vector env does not render: use None")
        self.frame_skip = check_int(frame_skip, "frame_skip", 1, 10_000)
        control_hz = check_number(control_hz, "control_hz", 0.0, None, low_open=True, unit="Hz")
        self.control_dt = 1.0 / control_hz
        self.dt = self.control_dt * self.frame_skip
        self.description = (
            description
            if isinstance(description, RobotDescription)
            else description_mod.load(description)
        )
        self.authority = authority_named(authority, self.description)
        self.task = make_task(task, self.description, self.control_dt, **task_options)
        base = presets.preset(disturbance)
        dist = base.with_fault(fault if fault is not None else base.fault)
        extra = self.task.default_payload if payload is None else payload
        check_number(extra, "payload", 0.0, MAX_PAYLOAD_KG, unit="kg")
        if extra:
            dist = dist.with_payload(extra)
        self.disturbances = dist
        self.batch = EpisodeBatch(
            self.num_envs,
            self.task,
            self.description,
            dist,
            self.authority,
            self.control_dt,
            check_number(max_closure_error, "max_closure_error", 0.0, None, low_open=True),
            integrator,
        )
        extras = self.task.extra_bounds() if self.task.extra_size else None
        self.single_observation_space = observation.space(self.description, extras)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_episode_steps = (
            None
            if max_episode_steps is None
            else check_int(max_episode_steps, "max_episode_steps", 1)
        )
        self._agent_steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False

    @property
    def action_torque(self) -> float:
        """N*m at each joint per unit of action (the authority's)."""
        return self.authority.torque

    # ---- Gymnasium VectorEnv API ------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (or those of ``options["reset_mask"]``); ``seed`` an int (env i gets
        seed + i), a list (one each) or None (each continues its generator)."""
        n = self.num_envs
        mask = np.ones(n, dtype=np.bool_)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=np.bool_)
            if mask.shape != (n,):
                raise ArgumentError("reset_mask", f"must have shape ({n},), got {mask.shape}")
        rows = np.flatnonzero(mask)
        seeds = _seeds(seed, n)
        obs = self.batch.reset(rows, [seeds[i] for i in rows])
        full = self._last_obs() if self._started else np.zeros((n, obs.shape[1]), np.float32)
        full[rows] = obs
        self._obs = full
        self._agent_steps[rows] = 0
        self._autoreset[rows] = False
        self._started = True
        return full.copy(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One agent step of every env (``frame_skip`` control periods); envs whose last step
        ended are reset instead (NEXT_STEP autoreset)."""
        if not self._started:
            raise RuntimeError("step() called before reset(): call reset() first")
        a = np.asarray(actions, dtype=np.float64)
        n = self.num_envs
        if a.shape != (n, 4):
            raise ValueError(f"actions must have shape ({n}, 4), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        restart = np.flatnonzero(self._autoreset)
        running = ~self._autoreset
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=np.bool_)
        truncated = np.zeros(n, dtype=np.bool_)
        reasons: dict[int, str] = {}
        active = running.copy()
        last = None
        for _ in range(self.frame_skip):
            if not active.any():
                break
            res = self.batch.step(a, active)
            reward += res.reward
            terminated |= res.terminated
            truncated |= res.truncated
            reasons.update(res.reasons)
            active &= ~(res.terminated | res.truncated)
            last = res
        reward /= self.frame_skip
        self._agent_steps[running] += 1
        if self.max_episode_steps is not None:
            truncated |= running & ~terminated & (self._agent_steps >= self.max_episode_steps)
            for i in np.flatnonzero(truncated & ~self.batch.ended):
                self.batch.finish(int(i))
        obs = last.obs if last is not None else self._last_obs()
        if len(restart):
            obs[restart] = self.batch.reset(restart)
            self._agent_steps[restart] = 0
        self._autoreset = terminated | truncated
        info = self._info(last, running, reasons)
        self._obs = obs
        return obs.copy(), reward, terminated, truncated, info

    def _last_obs(self) -> np.ndarray:
        return self._obs.copy()

    def _info(self, last: Any, running: np.ndarray, reasons: dict[int, str]) -> dict[str, Any]:
        if last is None:
            return {}
        info: dict[str, Any] = {
            "tracking_error": last.tracking_error,
            "_tracking_error": running.copy(),
            "sync_error": last.sync_error,
            "_sync_error": running.copy(),
            "torque": last.torque,
            "_torque": running.copy(),
            "action_clipped": last.clipped,
            "_action_clipped": running.copy(),
        }
        if reasons:
            why = np.full(self.num_envs, None, dtype=object)
            has = np.zeros(self.num_envs, dtype=np.bool_)
            for i, text in reasons.items():
                why[i], has[i] = text, True
            info["termination_reason"], info["_termination_reason"] = why, has
        return info

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release (one in-process kernel)."""


def _seeds(seed: Any, n: int) -> list[int | None]:
    if seed is None:
        return [None] * n
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ArgumentError("seed", f"must be an int or a list of {n} seeds, got {len(seeds)}")
    return seeds
