"""Randomized training trajectories and an env that changes trajectory per episode.

:func:`random_trajectory` draws a smooth periodic Cartesian path (a 3-D Lissajous curve with a
theta oscillation) that stays well inside the joint limits; its speeds span those of the
built-in figure8/helix/pick_and_place, so a residual trained on them does not extrapolate there.
:class:`TrajectoryPoolEnv` holds one ``Delta4TrackEnv`` per trajectory of a pool (the
reference is computed once, at construction) and picks one per episode from its seeded RNG.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from delta4_env.description import RobotDescription
from delta4_env.errors import UnreachablePoseError
from delta4_env.trajectories import Derivatives, Trajectory, _stack, joint_reference

MARGIN = math.radians(5.0)


def lissajous(
    center: Sequence[float],
    amplitude: Sequence[float],
    cycles: Sequence[int],
    phase: Sequence[float],
    period: float,
    name: str = "lissajous",
) -> Trajectory:
    """x_i(t) = c_i + A_i sin(2 pi n_i t / T + phi_i), i in (X, Y, Z, theta); exact derivatives."""
    c, a = np.asarray(center, float), np.asarray(amplitude, float)
    w = 2.0 * math.pi * np.asarray(cycles, float) / period
    ph = np.asarray(phase, float)

    def f(t: np.ndarray) -> Derivatives:
        arg = t[..., None] * w + ph
        s, co = np.sin(arg), np.cos(arg)
        x = c + a * s
        xd = a * w * co
        xdd = -a * w * w * s
        like = np.asarray(t, float)
        return (
            _stack(*np.moveaxis(x, -1, 0), like=like),
            _stack(*np.moveaxis(xd, -1, 0), like=like),
            _stack(*np.moveaxis(xdd, -1, 0), like=like),
        )

    return Trajectory(name, float(period), f, "random Lissajous training path")


def random_trajectory(
    rng: np.random.Generator,
    description: RobotDescription,
    dt: float = 1e-3,
    max_tries: int = 50,
) -> Trajectory:
    """A random reachable path 5 deg inside the joint limits (UnreachablePoseError if none)."""
    for _ in range(max_tries):
        period = float(rng.uniform(4.0, 12.0))
        center = [
            rng.uniform(-0.03, 0.03),
            rng.uniform(-0.03, 0.03),
            rng.uniform(-0.53, -0.47),
            rng.uniform(-0.2, 0.2),
        ]
        amplitude = [
            rng.uniform(0.02, 0.10),
            rng.uniform(0.02, 0.10),
            rng.uniform(0.0, 0.03),
            rng.uniform(0.0, 0.6),
        ]
        cycles = [1, int(rng.integers(1, 3)), int(rng.integers(1, 3)), int(rng.integers(1, 3))]
        phase = rng.uniform(0.0, 2.0 * math.pi, 4).tolist()
        traj = lissajous(center, amplitude, cycles, phase, period, name="random")
        try:
            ref = joint_reference(description, traj, period, dt)
        except (UnreachablePoseError, ValueError):
            continue
        inside = (ref.q > description.joint_lower + MARGIN) & (
            ref.q < description.joint_upper - MARGIN
        )
        if inside.all() and np.abs(ref.dq).max() < 1.0 and np.abs(ref.ddq).max() < 3.0:
            return traj
    raise UnreachablePoseError(f"no reachable random trajectory in {max_tries} draws")


class TrajectoryPoolEnv(gym.Env):
    """A Delta4Track env whose trajectory is drawn per episode from a pool.

    ``trajectories``: names or :class:`Trajectory` objects; ``weights``: their probabilities
    (default uniform); ``env_kwargs``: the other ``Delta4TrackEnv`` options (shared). The
    current env's ``dt``, ``description`` and ``reference`` are exposed like the env's own, so
    :func:`delta4_env.evaluation.run_episode` and the residual wrapper work unchanged.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        trajectories: Sequence[str | Trajectory],
        weights: Sequence[float] | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        from delta4_env.env import Delta4TrackEnv

        if not trajectories:
            raise ValueError("the trajectory pool is empty")
        self._factory = Delta4TrackEnv
        self._specs = list(trajectories)
        w = np.ones(len(self._specs)) if weights is None else np.asarray(weights, float)
        if w.shape != (len(self._specs),) or np.any(w < 0) or not w.sum() > 0:
            raise ValueError("weights must be one non-negative number per trajectory")
        self._p = w / w.sum()
        self._kwargs = dict(env_kwargs or {})
        self._envs: list[Any] = [None] * len(self._specs)
        self._current = self._env(0)
        self.observation_space = self._current.observation_space
        self.action_space = self._current.action_space
        self.dt = self._current.dt
        self.description = self._current.description

    def _env(self, i: int) -> Any:
        if self._envs[i] is None:
            self._envs[i] = self._factory(trajectory=self._specs[i], **self._kwargs)
        return self._envs[i]

    @property
    def reference(self) -> Any:
        return self._current.reference

    @property
    def trajectory(self) -> Trajectory:
        return self._current.trajectory

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        i = int(self.np_random.choice(len(self._specs), p=self._p))
        self._current = self._env(i)
        sub_seed = int(self.np_random.integers(2**31 - 1))
        obs, info = self._current.reset(seed=sub_seed, options=options)
        info["trajectory"] = self._current.trajectory.name
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._current.step(action)

    def close(self) -> None:
        for env in self._envs:
            if env is not None:
                env.close()
        super().close()
