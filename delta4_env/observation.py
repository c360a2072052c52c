"""The observation vector of every delta4 task, defined once (float32).

``[q(4), dq(4), q_ref(4), dq_ref(4), ddq_ref(4), e(4), eps(4)]`` then the task's own extras
(none for tracking): joint angles (rad) and velocities (rad/s) as measured, the reference and
its first two derivatives (rad, rad/s, rad/s^2), the tracking error e = q_ref - q (section 3.3)
and the synchronization error eps = H e (eq 7) from the measured angles, **in degrees** (the
unit of the paper's tables, and the scale at which every entry is O(1) under the nominal
motion: the paper's laws hold e within ~0.1-1 deg, while the angles are ~0.2-0.7 rad and the
reference's derivatives ~0.1-1). No normalization wrapper is needed.

The bounds are true bounds: the joint range +- 0.5 rad (an episode ends at the joint limits),
twice the velocity limit, :data:`MAX_REFERENCE_ACCELERATION` (a reference beyond it is refused
where it is made, :func:`delta4_env.trajectories.joint_reference`), errors within the joint
span plus 1 rad, in degrees; the env clips to them (NaN to the lower bound) so that nothing
outside the Box is ever returned. The numba kernels (:mod:`delta4_env._kernels`), the
controllers and the residual features take the offsets from here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from delta4_env.description import RobotDescription

#: Field names in order; each field holds one value per joint.
NAMES: tuple[str, ...] = ("q", "dq", "q_ref", "dq_ref", "ddq_ref", "e", "eps")
N_JOINTS = 4
SIZE = N_JOINTS * len(NAMES)

#: Offset of each field's first entry.
OFFSET: dict[str, int] = {name: N_JOINTS * i for i, name in enumerate(NAMES)}
# Integer offsets (numba reads module-level ints as compile-time constants).
Q0, DQ0, Q_REF0, DQ_REF0, DDQ_REF0, E0, EPS0 = (OFFSET[n] for n in NAMES)
#: The reference block [q_ref, dq_ref, ddq_ref] is contiguous: REF_SIZE entries from Q_REF0.
REF_SIZE = 3 * N_JOINTS
#: Degrees per radian: e and eps are observed in degrees.
ERROR_SCALE = 180.0 / np.pi
#: Largest joint reference acceleration (rad/s^2): the drives' peak torque (3.8 N*m) over the
#: heaviest joint inertia of the workspace (0.038 kg*m^2, docs/rig-model.md) is ~100 rad/s^2,
#: the most any joint of the rig can follow.
MAX_REFERENCE_ACCELERATION = 100.0

Q = slice(Q0, Q0 + N_JOINTS)
DQ = slice(DQ0, DQ0 + N_JOINTS)
Q_REF = slice(Q_REF0, Q_REF0 + N_JOINTS)
DQ_REF = slice(DQ_REF0, DQ_REF0 + N_JOINTS)
DDQ_REF = slice(DDQ_REF0, DDQ_REF0 + N_JOINTS)
E = slice(E0, E0 + N_JOINTS)
EPS = slice(EPS0, EPS0 + N_JOINTS)


def split(observation: np.ndarray) -> dict[str, np.ndarray]:
    """Named float64 views of one observation (SIZE,) or a batch (n, SIZE)."""
    obs = np.asarray(observation, dtype=np.float64)
    if obs.shape[-1] != SIZE:
        raise ValueError(f"observation must have {SIZE} entries in its last axis, got {obs.shape}")
    return {name: obs[..., OFFSET[name] : OFFSET[name] + N_JOINTS] for name in NAMES}


def bounds(desc: RobotDescription) -> dict[str, tuple[float, float]]:
    """(low, high) of each field: joint range +- 0.5 rad, twice the velocity limit,
    :data:`MAX_REFERENCE_ACCELERATION`, errors within the joint span (+1 rad of margin) in
    degrees, eps twice that."""
    span = float(np.max(desc.joint_upper - desc.joint_lower))
    q_lo, q_hi = float(np.min(desc.joint_lower)) - 0.5, float(np.max(desc.joint_upper)) + 0.5
    v = 2.0 * float(desc.max_joint_velocity)
    e = (span + 1.0) * ERROR_SCALE
    return {
        "q": (q_lo, q_hi),
        "dq": (-v, v),
        "q_ref": (q_lo, q_hi),
        "dq_ref": (-v, v),
        "ddq_ref": (-MAX_REFERENCE_ACCELERATION, MAX_REFERENCE_ACCELERATION),
        "e": (-e, e),
        "eps": (-2.0 * e, 2.0 * e),
    }


def space(
    desc: RobotDescription, extras: tuple[np.ndarray, np.ndarray] | None = None
) -> gym.spaces.Box:
    """The observation Box of a description (float32, :data:`SIZE` entries), with a task's
    ``extras`` (low, high) appended."""
    b = bounds(desc)
    low = np.repeat([b[n][0] for n in NAMES], N_JOINTS)
    high = np.repeat([b[n][1] for n in NAMES], N_JOINTS)
    if extras is not None:
        low, high = np.concatenate([low, extras[0]]), np.concatenate([high, extras[1]])
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def with_extras(
    obs: np.ndarray, extras: np.ndarray, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """The common observation(s) with a task's extras appended along the last axis, clipped to
    the Box ``low``..``high`` (a NaN goes to the low bound): the env's and the batch's rule."""
    full = np.concatenate([obs, np.asarray(extras).astype(np.float32)], axis=-1)
    return np.clip(np.nan_to_num(full, nan=-np.inf), low, high)
