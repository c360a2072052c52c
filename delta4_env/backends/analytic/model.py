"""Analytic joint-space dynamics of the Par4 robot, eq (5): the model (pure numpy reference).

M(q) q_ddot + C(q, q_dot) q_dot + G(q) + tau_f = tau, derived by virtual work from the
kinematic Jacobian. See :mod:`delta4_env.backends.analytic` for the model's assumptions; the
functions here are vectorized over leading batch axes and are the reference the compiled kernel
(:mod:`.kernel`) is tested against.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools

import numpy as np

from delta4_env import kinematics
from delta4_env.description import RobotDescription
from delta4_env.errors import KinematicsError, PhysicsError

GRAVITY = 9.81  # m/s^2, along -z

#: Newton on eq (1) stops when max |Phi_i| <= FK_TOL (m^2; a gap of ~1e-13 m).
FK_TOL = 1e-13
FK_MAX_ITER = 8

# ---- lumped parameters -------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LumpedModel:
    """The lumped-mass parameters of eq (5) derived from a description."""

    arm_inertia: float  # kg m^2 about each joint axis (bar + rotor + elbow point mass)
    arm_gravity: float  # N m: G_arm_i = -arm_gravity * cos(q_i)
    half_masses: tuple[float, float]  # kg: half A (sign +1), half B (sign -1), rods included
    platform_mass_matrix: np.ndarray  # M_x (4, 4) in x = (X, Y, Z, theta)

    @property
    def platform_mass(self) -> float:
        return self.half_masses[0] + self.half_masses[1]


@functools.lru_cache(maxsize=64)
def lumped_model(desc: RobotDescription) -> LumpedModel:
    """Arm inertia, arm gravity coefficient and platform mass matrix M_x of eq (5)."""
    L1 = desc.upper_arm_length
    m_u, m_rod = desc.upper_arm_mass, desc.rod_mass
    signs = np.asarray(desc.half_sign)
    n_a, n_b = int(np.sum(signs > 0)), int(np.sum(signs < 0))
    base = desc.platform_half_mass + 0.5 * desc.payload_mass
    m_a, m_b = base + m_rod * n_a, base + m_rod * n_b
    lev = 0.5 * desc.theta_lever
    m = m_a + m_b
    mx = np.diag([m, m, m, m * lev**2])
    mx[1, 3] = mx[3, 1] = (m_a - m_b) * lev
    return LumpedModel(
        arm_inertia=m_u * L1**2 / 3.0 + desc.rotor_inertia + m_rod * L1**2,
        arm_gravity=(0.5 * m_u + m_rod) * GRAVITY * L1,
        half_masses=(m_a, m_b),
        platform_mass_matrix=mx,
    )


# ---- pure-numpy reference (vectorized over leading axes) ----------------------------------


def _pose(desc: RobotDescription, q: np.ndarray, x: np.ndarray | None) -> np.ndarray:
    if x is not None:
        return np.asarray(x, dtype=float)
    try:
        return kinematics.forward(desc, q)[0]
    except KinematicsError as exc:
        raise PhysicsError(f"no platform pose for these joint angles: {exc}") from None


def task_jacobian(desc: RobotDescription, q: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
    """J_x = dx/dq (..., 4, 4), the inverse of kinematics.jacobian; x from FK if not given."""
    q = np.asarray(q, dtype=float)
    return _task_jacobian(desc, q, _pose(desc, q, x))


def _task_jacobian(desc: RobotDescription, q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """-(dPhi/dx)^-1 dPhi/dq: inv(kinematics.jacobian), finite where dPhi_i/dq_i vanishes."""
    jx, jq = kinematics.constraint_jacobians(desc, x, q)
    return -_solve(jx, _diag(jq))


def _pose_bias(
    desc: RobotDescription, x: np.ndarray, q: np.ndarray, dq: np.ndarray, jx: np.ndarray
) -> np.ndarray:
    """J_x_dot q_dot (..., 4): x_ddot at q_ddot = 0, exact (kinematics' second derivative)."""
    x_dot = np.einsum("...ij,...j->...i", jx, dq)
    ddq0 = kinematics.joint_accelerations(desc, x, x_dot, np.zeros_like(x), q, dq)
    return -np.einsum("...ij,...j->...i", jx, ddq0)


def mass_matrix(desc: RobotDescription, q: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
    """M(q) of eq (5), (..., 4, 4): I_arm * 1 + J_x^T M_x J_x."""
    lm = lumped_model(desc)
    jx = task_jacobian(desc, q, x)
    m = np.einsum("...ki,kl,...lj->...ij", jx, lm.platform_mass_matrix, jx)
    return m + lm.arm_inertia * np.eye(4)


def gravity_torque(
    desc: RobotDescription, q: np.ndarray, x: np.ndarray | None = None
) -> np.ndarray:
    """G(q) of eq (5), (..., 4): dV/dq, the torque that holds the robot still."""
    q = np.asarray(q, dtype=float)
    lm = lumped_model(desc)
    jx = task_jacobian(desc, q, x)
    return -lm.arm_gravity * np.cos(q) + lm.platform_mass * GRAVITY * jx[..., 2, :]


def bias_forces(
    desc: RobotDescription, q: np.ndarray, dq: np.ndarray, x: np.ndarray | None = None
) -> np.ndarray:
    """C(q, q_dot) q_dot + G(q) of eq (5), (..., 4)."""
    q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
    x = _pose(desc, q, x)
    lm = lumped_model(desc)
    jx = _task_jacobian(desc, q, x)
    w = np.einsum("kl,...l->...k", lm.platform_mass_matrix, _pose_bias(desc, x, q, dq, jx))
    w[..., 2] += lm.platform_mass * GRAVITY
    return -lm.arm_gravity * np.cos(q) + np.einsum("...ki,...k->...i", jx, w)


def _external_torque(jx: np.ndarray, f_ext: np.ndarray | None) -> np.ndarray | float:
    """J_x^T (F, 0): a force F (..., 3) on the platform centre as joint torques."""
    if f_ext is None:
        return 0.0
    return np.einsum("...ki,...k->...i", jx[..., :3, :], np.asarray(f_ext, dtype=float))


def forward_dynamics(
    desc: RobotDescription,
    q: np.ndarray,
    dq: np.ndarray,
    tau: np.ndarray,
    *,
    x: np.ndarray | None = None,
    f_ext: np.ndarray | None = None,
) -> np.ndarray:
    """q_ddot (..., 4) from eq (5) with tau the net joint torque (friction already subtracted)
    and ``f_ext`` (..., 3) an optional force on the platform centre."""
    q = np.asarray(q, dtype=float)
    x = _pose(desc, q, x)
    m = mass_matrix(desc, q, x)
    rhs = np.asarray(tau, dtype=float) - bias_forces(desc, q, dq, x)
    if f_ext is not None:
        rhs = rhs + _external_torque(task_jacobian(desc, q, x), f_ext)
    return np.linalg.solve(m, rhs[..., None])[..., 0]


def inverse_dynamics(
    desc: RobotDescription,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    x: np.ndarray | None = None,
) -> np.ndarray:
    """tau = M(q) q_ddot + C(q, q_dot) q_dot + G(q), eq (5) without friction, (..., 4).

    Evaluated as I_arm q_ddot - arm_gravity cos q + J_x^T (M_x x_ddot + m g z) with the platform
    acceleration x_ddot = J_x q_ddot + J_x_dot q_dot: one Jacobian for all three terms (this is
    the per-step cost of the computed-torque controller).
    """
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    ddq = np.asarray(ddq, dtype=float)
    x = _pose(desc, q, x)
    lm = lumped_model(desc)
    jx = _task_jacobian(desc, q, x)
    x_ddot = np.einsum("...ij,...j->...i", jx, ddq) + _pose_bias(desc, x, q, dq, jx)
    w = np.einsum("kl,...l->...k", lm.platform_mass_matrix, x_ddot)
    w[..., 2] += lm.platform_mass * GRAVITY
    return lm.arm_inertia * ddq - lm.arm_gravity * np.cos(q) + np.einsum("...ki,...k->...i", jx, w)


def energy(
    desc: RobotDescription, q: np.ndarray, dq: np.ndarray, x: np.ndarray | None = None
) -> np.ndarray:
    """Total energy 1/2 q_dot^T M q_dot + V (J), V = 0 with arms horizontal and Z = 0, (...)."""
    q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
    x = _pose(desc, q, x)
    lm = lumped_model(desc)
    kin = 0.5 * np.einsum("...i,...ij,...j->...", dq, mass_matrix(desc, q, x), dq)
    pot = -lm.arm_gravity * np.sum(np.sin(q), axis=-1) + lm.platform_mass * GRAVITY * x[..., 2]
    return kin + pot


def _diag(v: np.ndarray) -> np.ndarray:
    """Stack of diagonal matrices (..., 4, 4) from (..., 4)."""
    return v[..., :, None] * np.eye(v.shape[-1])


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a y = b over a stack, b (..., 4) or (..., 4, k); an exactly singular member gives
    NaN instead of raising for the whole stack."""
    vector = b.ndim == a.ndim - 1
    rhs = b[..., None] if vector else b
    try:
        y = np.linalg.solve(a, rhs)
    except np.linalg.LinAlgError:
        y = np.full(np.broadcast_shapes(a.shape[:-2], rhs.shape[:-2]) + rhs.shape[-2:], np.nan)
        for i in np.ndindex(y.shape[:-2]):
            with contextlib.suppress(np.linalg.LinAlgError):
                y[i] = np.linalg.solve(a[i], rhs[i])
    return y[..., 0] if vector else y


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v
