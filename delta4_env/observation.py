"""The observation vector of every delta4 task, defined once (float32, SI units).

``[q(4), dq(4), q_ref(4), dq_ref(4), ddq_ref(4), e(4), eps(4)]``: joint angles (rad) and
velocities (rad/s) as measured, the reference and its first two derivatives, the tracking error
e = q_ref - q (section 3.3) and the synchronization error eps = H e (eq 7), both from the
measured angles. The numba kernels (:mod:`delta4_env._kernels`), the controllers and the
residual features take the offsets from here; nothing else writes the layout down.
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
    """(low, high) of each field: joint range +- 0.5 rad, twice the velocity limit, 1e4 rad/s^2,
    errors within the joint span (+1 rad of margin), eps twice that."""
    span = float(np.max(desc.joint_upper - desc.joint_lower))
    q_lo, q_hi = float(np.min(desc.joint_lower)) - 0.5, float(np.max(desc.joint_upper)) + 0.5
    v = 2.0 * float(desc.max_joint_velocity)
    return {
        "q": (q_lo, q_hi),
        "dq": (-v, v),
        "q_ref": (q_lo, q_hi),
        "dq_ref": (-v, v),
        "ddq_ref": (-1e4, 1e4),
        "e": (-span - 1.0, span + 1.0),
        "eps": (-2.0 * span - 2.0, 2.0 * span + 2.0),
    }


def space(desc: RobotDescription) -> gym.spaces.Box:
    """The observation Box of a description (float32, :data:`SIZE` entries)."""
    b = bounds(desc)
    low = np.repeat([b[n][0] for n in NAMES], N_JOINTS).astype(np.float32)
    high = np.repeat([b[n][1] for n in NAMES], N_JOINTS).astype(np.float32)
    return gym.spaces.Box(low, high, dtype=np.float32)
