"""Layout of the Delta4Track-v0 observation vector (float32, SI units).

``[q(4), dq(4), q_ref(4), dq_ref(4), ddq_ref(4), e(4), eps(4)]``: joint angles (rad) and
velocities (rad/s), the reference and its first two derivatives, the tracking error
e = q_ref - q (section 3.3) and the synchronization error eps = H e (eq 7).
Policies slice it with the constants below rather than with literal indices.
"""

from __future__ import annotations

import numpy as np

Q = slice(0, 4)
DQ = slice(4, 8)
Q_REF = slice(8, 12)
DQ_REF = slice(12, 16)
DDQ_REF = slice(16, 20)
E = slice(20, 24)
EPS = slice(24, 28)
SIZE = 28
NAMES = ("q", "dq", "q_ref", "dq_ref", "ddq_ref", "e", "eps")


def split(observation: np.ndarray) -> dict[str, np.ndarray]:
    """Named float64 views of one observation (28,) or a batch (n, 28)."""
    obs = np.asarray(observation, dtype=np.float64)
    if obs.shape[-1] != SIZE:
        raise ValueError(f"observation must have {SIZE} entries in its last axis, got {obs.shape}")
    return {name: obs[..., 4 * i : 4 * i + 4] for i, name in enumerate(NAMES)}
