"""Randomized training trajectories.

:func:`random_trajectory` draws a smooth periodic Cartesian path (a 3-D Lissajous curve with a
theta oscillation) that stays well inside the joint limits; its speeds span those of the
built-in figure8/helix/pick_and_place, so a residual trained on them does not extrapolate there.
A pool of them is a tracking task's ``trajectory`` (:class:`delta4_env.tasks.track.TrackTask`
draws one per episode from the env's seeded generator, one engine for all).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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
