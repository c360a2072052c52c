"""The residual policy's observation: the env observation scaled to O(1), float32, bounded.

``[e, e_dot, eps, q_ref, dq_ref, ddq_ref]`` (24 values, 4 per group), from the env observation
(:mod:`delta4_env.observation`) by one affine map then a clip to +-:data:`BOUND`:

==========  =====================================  =========================================
group       source                                 scale (1 unit =)
==========  =====================================  =========================================
e           e = q_ref - q                          0.1 deg (the SSMC's error is ~0.1 deg)
e_dot       dq_ref - dq (measured velocity)        100 deg/s (encoder-difference noise is
                                                   ~22 deg/s per count at 1 ms)
eps         eps = H e                              0.1 deg
q_ref       (q_ref - joint mid-range)              half the joint range
dq_ref      joint reference velocity               0.5 rad/s
ddq_ref     joint reference acceleration           1 rad/s^2
==========  =====================================  =========================================

The residual never sees the base controller's action (it is a function of the state only).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from delta4_env import observation as obs_layout
from delta4_env.description import RobotDescription

GROUPS: tuple[str, ...] = ("e", "e_dot", "eps", "q_ref", "dq_ref", "ddq_ref")
#: The reference only: a pure feed-forward residual (no feedback through the residual).
REFERENCE: tuple[str, ...] = ("q_ref", "dq_ref", "ddq_ref")
SIZE = 4 * len(GROUPS)
BOUND = 10.0
#: Bumped whenever the map changes: a model trained on another version is refused. (The env's
#: observation of e and eps moved from rad to degrees; the features are the same numbers.)
VERSION = 1

DEG = math.degrees(1.0)


def check_groups(groups: object) -> tuple[str, ...]:
    """A non-empty subset of :data:`GROUPS`, kept in the order of :data:`GROUPS`."""
    if isinstance(groups, str):
        groups = tuple(g.strip() for g in groups.split(",") if g.strip())
    try:
        chosen = tuple(groups)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"feature groups must be a list of names, got {groups!r}") from None
    unknown = [g for g in chosen if g not in GROUPS]
    if unknown or not chosen:
        raise ValueError(
            f"feature groups must be a non-empty subset of {', '.join(GROUPS)}, got {list(chosen)}"
        )
    return tuple(g for g in GROUPS if g in chosen)


class ResidualFeatures:
    """``features(obs)`` for one env observation (28,) or a batch (n, 28) -> float32 (.., 4 G).

    ``groups``: which of :data:`GROUPS` the residual sees (default: all, 24 values).
    """

    version = VERSION

    def __init__(self, description: RobotDescription, groups: object = GROUPS) -> None:
        self.groups = check_groups(groups)
        self.size = 4 * len(self.groups)
        lower = np.broadcast_to(np.asarray(description.joint_lower, dtype=np.float64), (4,))
        upper = np.broadcast_to(np.asarray(description.joint_upper, dtype=np.float64), (4,))
        mid, half = (upper + lower) / 2.0, (upper - lower) / 2.0
        A = np.zeros((SIZE, obs_layout.SIZE))
        b = np.zeros(SIZE)
        eye = np.eye(4)

        def rows(group: str) -> slice:
            i = GROUPS.index(group)
            return slice(4 * i, 4 * i + 4)

        A[rows("e"), obs_layout.E] = eye * 10.0  # the env observes e and eps in degrees
        A[rows("e_dot"), obs_layout.DQ_REF] = eye * DEG / 100.0
        A[rows("e_dot"), obs_layout.DQ] = -eye * DEG / 100.0
        A[rows("eps"), obs_layout.EPS] = eye * 10.0
        A[rows("q_ref"), obs_layout.Q_REF] = np.diag(1.0 / half)
        b[rows("q_ref")] = -mid / half
        A[rows("dq_ref"), obs_layout.DQ_REF] = eye / 0.5
        A[rows("ddq_ref"), obs_layout.DDQ_REF] = eye / 1.0
        keep = np.concatenate(
            [np.arange(4 * GROUPS.index(g), 4 * GROUPS.index(g) + 4) for g in self.groups]
        )
        self._A = np.ascontiguousarray(A[keep])  # (features, 28)
        self._b = b[keep]
        self.observation_space = gym.spaces.Box(-BOUND, BOUND, shape=(self.size,), dtype=np.float32)

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != obs_layout.SIZE:
            raise ValueError(
                f"observation must have {obs_layout.SIZE} entries in its last axis, got {obs.shape}"
            )
        # an elementwise product summed over each row's contiguous 28 entries: the same
        # operations in the same order for one observation and for a batch (a BLAS matmul
        # would sum a batch in another order, and env i of a batch would differ from a
        # single env in the last bit)
        out = np.sum(obs[..., None, :] * self._A, axis=-1) + self._b
        np.clip(out, -BOUND, BOUND, out=out)
        return out.astype(np.float32)

    def names(self) -> list[str]:
        return [f"{g}[{j + 1}]" for g in self.groups for j in range(4)]
