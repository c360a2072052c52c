"""Kinematics of the 4-DOF parallel robot, pure numpy, vectorized over poses.

Pose x = (X, Y, Z, theta) in m and rad; joint angles q (4,) in rad, q = 0 horizontal, q > 0 down.
Every function accepts arrays with any leading batch shape: x (..., 4), q (..., 4).

- Closure constraint, eq (1): |A_i(q_i) D_i(x)| = L2 for each arm i.
- IK, eqs (2)-(3): E_i sin q_i + F_i cos q_i + G_i = 0, solved with t = tan(q/2) as
  q_i = 2 atan2(-E_i - sqrt(E_i^2 + F_i^2 - G_i^2), G_i - F_i). The paper prints "+G_i^2"
  under the root, a typo (see the README); no real root iff G_i^2 > E_i^2 + F_i^2. The code
  evaluates the same root as 2 atan2(G_i + F_i, -E_i + sqrt(...)), stable where G_i = F_i.
- FK, eq (4): Newton-Raphson on the four closure equations, from a previous pose.
- Exact joint velocities and accelerations from the differentiated closure equations.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from delta4_env.errors import KinematicsError, UnreachablePoseError


class RobotDescription(Protocol):
    """What kinematics reads of a :class:`delta4_env.description.RobotDescription` (which
    validates itself with :func:`inverse`: this module sits below it)."""

    base_points: np.ndarray
    radial: np.ndarray
    half_sign: tuple[float, ...]
    home_pose: tuple[float, ...]
    upper_arm_length: float
    lower_arm_length: float
    platform_radius: float
    slide_limit: float
    theta_lever: float


_Z = np.array([0.0, 0.0, 1.0])
_Y = np.array([0.0, 1.0, 0.0])


def _theta_arm(desc: RobotDescription) -> np.ndarray:
    """dD_i/dtheta along y: +-lever/2 for the two platform halves (4,)."""
    return 0.5 * desc.theta_lever * np.asarray(desc.half_sign)


def platform_points(desc: RobotDescription, x: np.ndarray) -> np.ndarray:
    """Platform attachment centres D_i(x), shape (..., 4, 3)."""
    x = np.asarray(x, dtype=float)
    p = x[..., None, :3]
    slide = (_theta_arm(desc) * x[..., 3:4])[..., None] * _Y
    return p + desc.platform_radius * desc.radial + slide


def elbow_points(desc: RobotDescription, q: np.ndarray) -> np.ndarray:
    """Upper-arm end centres A_i(q_i) = B_i + L1 (cos q_i r_i - sin q_i z), shape (..., 4, 3)."""
    q = np.asarray(q, dtype=float)[..., None]
    return desc.base_points + desc.upper_arm_length * (np.cos(q) * desc.radial - np.sin(q) * _Z)


def _elbow_derivatives(desc: RobotDescription, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dA_i/dq_i and d2A_i/dq_i2, each (..., 4, 3)."""
    q = np.asarray(q, dtype=float)[..., None]
    L1 = desc.upper_arm_length
    d1 = L1 * (-np.sin(q) * desc.radial - np.cos(q) * _Z)
    d2 = L1 * (-np.cos(q) * desc.radial + np.sin(q) * _Z)
    return d1, d2


def ik_coefficients(desc: RobotDescription, x: np.ndarray) -> tuple[np.ndarray, ...]:
    """E_i, F_i, G_i of eq (2), each (..., 4).

    With w = D_i - B_i, eq (1) reads |w|^2 - 2 L1 (w.r_i cos q - w_z sin q) + L1^2 - L2^2 = 0.
    """
    w = platform_points(desc, x) - desc.base_points
    L1, L2 = desc.upper_arm_length, desc.lower_arm_length
    E = 2.0 * L1 * w[..., 2]
    F = -2.0 * L1 * np.einsum("...ij,ij->...i", w, desc.radial)
    G = np.einsum("...ij,...ij->...i", w, w) + L1**2 - L2**2
    return E, F, G


def _describe(x: np.ndarray, times: np.ndarray | None, index: tuple[int, ...]) -> str:
    pose = ", ".join(f"{v:.4g}" for v in np.asarray(x)[index][:4])
    where = f" at t = {float(np.asarray(times)[index]):.4g} s" if times is not None else ""
    return f"pose (X, Y, Z, theta) = ({pose}){where}"


def inverse(desc: RobotDescription, x: np.ndarray, times: np.ndarray | None = None) -> np.ndarray:
    """Joint angles q (..., 4) for poses x (..., 4), eq (3) with the corrected root sign.

    ``times`` (shape x.shape[:-1]) is only used to name the first unreachable sample.
    Raises :class:`UnreachablePoseError` naming the pose (and time) if any arm cannot reach.
    """
    x = np.asarray(x, dtype=float)
    if x.shape[-1:] != (4,):
        raise ValueError(f"poses must have shape (..., 4), got {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = np.argwhere(~np.all(np.isfinite(x), axis=-1))[0]
        raise UnreachablePoseError(f"non-finite {_describe(x, times, tuple(bad))}")
    E, F, G = ik_coefficients(desc, x)
    disc = E * E + F * F - G * G
    if np.any(disc < 0.0):
        bad = np.argwhere(np.any(disc < 0.0, axis=-1))[0]
        arm = int(np.argmax(disc[tuple(bad)] < 0.0)) + 1
        raise UnreachablePoseError(
            f"{_describe(x, times, tuple(bad))} is unreachable: arm {arm} cannot close its loop "
            "(G^2 > E^2 + F^2 in eq 3)"
        )
    slide = x[..., 3] * desc.theta_lever
    if np.any(np.abs(slide) > desc.slide_limit):
        bad = np.argwhere(np.abs(slide) > desc.slide_limit)[0]
        raise UnreachablePoseError(
            f"{_describe(x, times, tuple(bad))} is unreachable: |theta| exceeds the platform "
            f"slide limit {desc.slide_limit / desc.theta_lever:.3f} rad"
        )
    # eq (3) corrected, t = (-E - sqrt(disc)) / (G - F), written in its rationalized form
    # t = (G + F) / (-E + sqrt(disc)): the same root, but no 0/0 where G = F (a surface inside
    # the workspace, e.g. straight below the home pose at Z = -0.5197 m).
    q = 2.0 * np.arctan2(G + F, -E + np.sqrt(disc))
    return np.mod(q + np.pi, 2.0 * np.pi) - np.pi  # wrap to [-pi, pi)


class ConstraintJacobians(NamedTuple):
    """Partial derivatives of the closure equations Phi_i = |D_i - A_i|^2 - L2^2."""

    jx: np.ndarray  # dPhi/dx, (..., 4, 4)
    jq: np.ndarray  # dPhi_i/dq_i, (..., 4): the joint Jacobian is diagonal


def constraint_jacobians(
    desc: RobotDescription, x: np.ndarray, q: np.ndarray
) -> ConstraintJacobians:
    """dPhi/dx (4x4) and the diagonal dPhi/dq at a closed configuration."""
    a = platform_points(desc, x) - elbow_points(desc, q)
    dA, _ = _elbow_derivatives(desc, q)
    jx = 2.0 * np.concatenate([a, (a[..., 1] * _theta_arm(desc))[..., None]], axis=-1)
    jq = -2.0 * np.einsum("...ij,...ij->...i", a, dA)
    return ConstraintJacobians(jx, jq)


def jacobian(desc: RobotDescription, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Inverse-kinematic Jacobian dq/dx (..., 4, 4): q_dot = J x_dot."""
    jx, jq = constraint_jacobians(desc, x, q)
    return -jx / jq[..., :, None]


def _velocity_terms(desc, x, x_dot, q):
    a = platform_points(desc, x) - elbow_points(desc, q)
    dA, d2A = _elbow_derivatives(desc, q)
    x_dot = np.asarray(x_dot, dtype=float)
    d_dot = x_dot[..., None, :3] + (_theta_arm(desc) * x_dot[..., 3:4])[..., None] * _Y
    a_dA = np.einsum("...ij,...ij->...i", a, dA)
    return a, dA, d2A, d_dot, a_dA


def joint_velocities(
    desc: RobotDescription, x: np.ndarray, x_dot: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """q_dot from d/dt of eq (1): a_i . (D_i_dot - A_i' q_i_dot) = 0."""
    a, _, _, d_dot, a_dA = _velocity_terms(desc, x, x_dot, q)
    return np.einsum("...ij,...ij->...i", a, d_dot) / a_dA


def joint_accelerations(
    desc: RobotDescription,
    x: np.ndarray,
    x_dot: np.ndarray,
    x_ddot: np.ndarray,
    q: np.ndarray,
    q_dot: np.ndarray,
) -> np.ndarray:
    """q_ddot from d2/dt2 of eq (1): a_dot.a_dot + a.(D_ddot - A'' q_dot^2 - A' q_ddot) = 0."""
    a, dA, d2A, d_dot, a_dA = _velocity_terms(desc, x, x_dot, q)
    x_ddot = np.asarray(x_ddot, dtype=float)
    q_dot = np.asarray(q_dot, dtype=float)[..., None]
    d_ddot = x_ddot[..., None, :3] + (_theta_arm(desc) * x_ddot[..., 3:4])[..., None] * _Y
    a_dot = d_dot - dA * q_dot
    num = np.einsum("...ij,...ij->...i", a_dot, a_dot) + np.einsum(
        "...ij,...ij->...i", a, d_ddot - d2A * q_dot**2
    )
    return num / a_dA


def closure_residual(desc: RobotDescription, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Phi_i(x, q) = |D_i - A_i|^2 - L2^2, (..., 4); zero on a closed configuration."""
    a = platform_points(desc, x) - elbow_points(desc, q)
    return np.einsum("...ij,...ij->...i", a, a) - desc.lower_arm_length**2


def forward(
    desc: RobotDescription,
    q: np.ndarray,
    x0: np.ndarray | None = None,
    tol: float = 1e-12,
    max_iter: int = 30,
) -> tuple[np.ndarray, int]:
    """FK by Newton-Raphson on eq (1) (the paper's eq 4), from x0 (default: the home pose).

    Returns (x, iterations). ``tol`` bounds the largest residual |Phi_i| in m^2.
    Raises :class:`KinematicsError` if it does not converge within ``max_iter``.
    """
    q = np.asarray(q, dtype=float)
    if x0 is None:
        x = np.broadcast_to(np.asarray(desc.home_pose, dtype=float), q.shape).copy()
    else:
        x = np.array(np.broadcast_to(np.asarray(x0, dtype=float), q.shape))
    for iteration in range(max_iter + 1):
        phi = closure_residual(desc, x, q)
        if np.all(np.abs(phi) <= tol):
            return x, iteration
        jx, _ = constraint_jacobians(desc, x, q)
        x = x - np.linalg.solve(jx, phi[..., None])[..., 0]
    raise KinematicsError(
        f"forward kinematics did not converge in {max_iter} iterations "
        f"(max residual {np.max(np.abs(phi)):.3g} m^2)"
    )
