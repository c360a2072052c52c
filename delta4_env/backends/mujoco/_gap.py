"""Loop-closure gap of the MuJoCo model from its current ``qpos`` (numba kernel).

The geometry is that of :func:`delta4_env.backends._closure.closure_gap` (the PyBullet model's
kernel); only the state layout differs: per arm a hinge and two ball quaternions (w, x, y, z),
then the platform's free joint (position, quaternion w, x, y, z) and its slide.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from delta4_env.backends._closure import closure_gap


@njit(cache=True)
def closure_gap_qpos(
    qpos: np.ndarray,
    base_points: np.ndarray,
    azimuths: np.ndarray,
    rod_offsets: np.ndarray,
    local_points: np.ndarray,
    on_half_b: np.ndarray,
    upper_arm: float,
    lower_arm: float,
) -> float:
    """Largest distance (m) between a rod end and its platform attachment point."""
    q = np.empty(4)
    quats = np.empty((8, 4))
    for i in range(4):
        q[i] = qpos[9 * i]
        for j in range(2):
            a = 9 * i + 1 + 4 * j
            k = 2 * i + j
            quats[k, 0], quats[k, 1], quats[k, 2] = qpos[a + 1], qpos[a + 2], qpos[a + 3]
            quats[k, 3] = qpos[a]
    pos = (qpos[36], qpos[37], qpos[38])
    quat = (qpos[40], qpos[41], qpos[42], qpos[39])
    return closure_gap(
        q,
        quats,
        pos,
        quat,
        qpos[43],
        base_points,
        azimuths,
        rod_offsets,
        local_points,
        on_half_b,
        upper_arm,
        lower_arm,
    )
