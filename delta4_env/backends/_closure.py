"""Loop-closure gap of the PyBullet model, from current joint-level state (numba kernel).

PyBullet's cached link transforms lag one step behind the joint positions after
``stepSimulation`` (measured: a 0.063 mm phantom gap on the paper circle, exactly v*dt), and
asking it to recompute them costs ~70 us a step. The gap is therefore computed here from what is
current: the four arm angles, the eight rod ball-joint quaternions, the platform base pose and
its slide. Rod end k = B_i + Rz(alpha_i) Ry(q_i) [(L1, y_k, 0) + R(quat_k) (L2, 0, 0)];
platform point k = p_A + R_A (local_k - s y [k on half B]).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def closure_gap(
    q: np.ndarray,  # (4,)
    rod_quats: np.ndarray,  # (8, 4) x, y, z, w
    base_pos: tuple[float, float, float],  # as PyBullet returns it: no array conversion
    base_quat: tuple[float, float, float, float],
    slide: float,
    base_points: np.ndarray,  # (4, 3)
    azimuths: np.ndarray,  # (4,)
    rod_offsets: np.ndarray,  # (8,) y offset of rod k in its arm frame
    local_points: np.ndarray,  # (8, 3) on the platform half, half-A frame
    on_half_b: np.ndarray,  # (8,) 1.0 for half B
    upper_arm: float,
    lower_arm: float,
) -> float:
    """Largest distance (m) between a rod end and its platform attachment point."""
    bx, by, bz, bw = base_quat[0], base_quat[1], base_quat[2], base_quat[3]
    worst = 0.0
    for k in range(8):
        i = k // 2
        x, y, z, w = rod_quats[k, 0], rod_quats[k, 1], rod_quats[k, 2], rod_quats[k, 3]
        # rod axis in the arm frame: R(quat) (1, 0, 0)
        ux = 1.0 - 2.0 * (y * y + z * z)
        uy = 2.0 * (x * y + z * w)
        uz = 2.0 * (x * z - y * w)
        ax = upper_arm + lower_arm * ux
        ay = rod_offsets[k] + lower_arm * uy
        az = lower_arm * uz
        # Ry(q): (x, y, z) -> (c x + s z, y, -s x + c z)
        cq, sq = np.cos(q[i]), np.sin(q[i])
        rx = cq * ax + sq * az
        rz = -sq * ax + cq * az
        ca, sa = np.cos(azimuths[i]), np.sin(azimuths[i])
        ex = base_points[i, 0] + ca * rx - sa * ay
        ey = base_points[i, 1] + sa * rx + ca * ay
        ez = base_points[i, 2] + rz
        # platform point: p_A + R_A v, v = local - s y on half B
        vx = local_points[k, 0]
        vy = local_points[k, 1] - slide * on_half_b[k]
        vz = local_points[k, 2]
        tx = 2.0 * (by * vz - bz * vy)
        ty = 2.0 * (bz * vx - bx * vz)
        tz = 2.0 * (bx * vy - by * vx)
        px = base_pos[0] + vx + bw * tx + (by * tz - bz * ty)
        py = base_pos[1] + vy + bw * ty + (bz * tx - bx * tz)
        pz = base_pos[2] + vz + bw * tz + (bx * ty - by * tx)
        dx, dy, dz = ex - px, ey - py, ez - pz
        gap = dx * dx + dy * dy + dz * dz
        if gap > worst:
            worst = gap
    return np.sqrt(worst)
