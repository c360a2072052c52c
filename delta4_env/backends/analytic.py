"""Analytic joint-space dynamics of the Par4 robot, eq (5): M(q) q_ddot + C(q, q_dot) q_dot + G(q)
+ tau_f = tau, and a fast backend that integrates it.

Model (the standard Delta/Par4 lumped-mass simplification, derived by virtual work):

- each rod's mass is split half to its elbow end (a point mass at L1 on the upper arm) and half
  to its platform end (added to its platform half); rod rotational inertia is neglected;
- upper arm: uniform bar, inertia ``upper_arm_mass * L1^2 / 3`` about the joint axis, plus
  ``rotor_inertia``, plus the elbow point masses (``rod_mass`` per arm: two rods, half each);
- the platform is two translating halves, half A (half_sign +1) moving with p_dot + l theta_dot y
  and half B with p_dot - l theta_dot y, l = theta_lever / 2; each half weighs
  ``platform_half_mass + payload_mass / 2`` plus ``rod_mass`` per arm it carries. Their kinetic
  energy gives a constant 4x4 mass matrix M_x in x = (X, Y, Z, theta) (the halves' inertia
  ``platform_half_inertia`` does not enter: they do not rotate);
- gravity is -9.81 m/s^2 along z; no joint limits, slide limit or contacts are modelled.

With J_x = dx/dq (the inverse of :func:`delta4_env.kinematics.jacobian`) and the exact
x_ddot = J_x q_ddot + J_x_dot q_dot (the bias J_x_dot q_dot from the twice-differentiated closure
equations, as in :func:`delta4_env.kinematics.joint_accelerations` with x_ddot = 0):

    M(q)  = I_arm * 1 + J_x^T M_x J_x
    C q_dot = J_x^T M_x J_x_dot q_dot
    G(q)  = -(m_u / 2 + m_rod) g L1 cos(q_i) + J_x^T (0, 0, m_platform g, 0)

An external force F on the platform centre adds J_x^T (F, 0) to the joint torques.

Two implementations of the same equations: pure-numpy functions built on
:mod:`delta4_env.kinematics` (the reference, vectorized over a leading batch axis), and a numba
kernel (used when numba is importable, unless ``DELTA4_NUMBA=0``) that steps N robots in one
compiled loop. :class:`AnalyticBatch` integrates with semi-implicit Euler (default) or ROS2, a
2nd-order Rosenbrock method, at h = control_dt / substeps; in both the friction slope is taken
implicitly (near dq = 0 it is coulomb / stribeck_velocity, too stiff for an explicit 1 ms step).
The pose x is tracked by Newton on eq (1) from a second-order Taylor predictor.

Measured on one core of this machine (``python -m delta4_env.backends.analytic``): one
:class:`AnalyticBackend` step 4.5 us (Euler) / 5.3 us (ROS2), i.e. >200x real time at 1 kHz;
:class:`AnalyticBatch` with N = 256, 1.2e6 (Euler) / 6.1e5 (ROS2) robot-steps/s. Accuracy at
1 ms against a fine-step reference over 0.5 s (5x-speed circle under a stiff PD): Euler 0.012
deg, ROS2 3e-6 deg.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os

import numpy as np

from delta4_env import kinematics
from delta4_env.backends.base import Backend, PlantConfig
from delta4_env.description import RobotDescription
from delta4_env.description import load as load_description
from delta4_env.errors import KinematicsError, PhysicsError

GRAVITY = 9.81  # m/s^2, along -z

try:  # numba is optional: every path has a pure-numpy fallback
    import numba

    HAVE_NUMBA = os.environ.get("DELTA4_NUMBA", "1") != "0"
except ImportError:  # pragma: no cover - numba is installed in the project venv
    numba = None
    HAVE_NUMBA = False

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


# ---- compiled kernel ------------------------------------------------------------------------

# Layout of the parameter vector the kernel reads.
_P_COS, _P_SIN, _P_LEV, _P_COU, _P_VIS = 0, 4, 8, 12, 16
_P_R, _P_RP, _P_L1, _P_L2 = 20, 21, 22, 23
_P_IARM, _P_GARM, _P_MT, _P_C, _P_ITH, _P_MTG, _P_VS, _P_TOL = 24, 25, 26, 27, 28, 29, 30, 31
_P_RIP_A, _P_RIP_PH, _P_RIP_N = 32, 36, 40
_P_SIZE = 41
_WS_ROWS = 51  # rows of the (_WS_ROWS, 4) kernel workspace, reused for every robot
_SINGULAR = 1e-12  # |LU pivot| below this (m): the platform is at a singular pose
#: Integrators: semi-implicit Euler, or ROS2 (2-stage, 2nd-order Rosenbrock-W, gamma 1 + 1/sqrt 2).
EULER, ROS2 = 0, 1
INTEGRATORS = {"euler": EULER, "ros2": ROS2}
_ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)

if HAVE_NUMBA:
    _jit = numba.njit(cache=True, nogil=True)
    _inline = numba.njit(cache=True, nogil=True, inline="always")
else:

    def _jit(fn):
        return fn

    _inline = _jit


#: Per-robot status codes of :class:`AnalyticBatch`.
OK, FK_FAILED, SINGULAR, NON_FINITE = 0, 1, 2, 3
_STATUS_TEXT = {
    FK_FAILED: "forward kinematics (eq 4) did not converge",
    SINGULAR: "the platform reached a singular pose",
    NON_FINITE: "the state became non-finite",
}


def kernel_parameters(plant: PlantConfig) -> np.ndarray:
    """The flat float64 parameter vector of the compiled kernel, from the plant's truth."""
    desc = plant.description
    lm = lumped_model(desc)
    a = np.asarray(desc.arm_azimuths)
    p = np.zeros(_P_SIZE)
    p[_P_COS : _P_COS + 4] = np.cos(a)
    p[_P_SIN : _P_SIN + 4] = np.sin(a)
    p[_P_LEV : _P_LEV + 4] = 0.5 * desc.theta_lever * np.asarray(desc.half_sign)
    p[_P_COU : _P_COU + 4] = plant.coulomb
    p[_P_VIS : _P_VIS + 4] = plant.viscous
    p[_P_R], p[_P_RP] = desc.base_radius, desc.platform_radius
    p[_P_L1], p[_P_L2] = desc.upper_arm_length, desc.lower_arm_length
    p[_P_IARM], p[_P_GARM] = lm.arm_inertia, lm.arm_gravity
    mx = lm.platform_mass_matrix
    p[_P_MT], p[_P_C], p[_P_ITH] = mx[0, 0], mx[1, 3], mx[3, 3]
    p[_P_MTG] = lm.platform_mass * GRAVITY
    p[_P_VS] = plant.stribeck_velocity
    p[_P_TOL] = FK_TOL
    p[_P_RIP_A : _P_RIP_A + 4] = plant.ripple_amplitude
    p[_P_RIP_PH : _P_RIP_PH + 4] = plant.ripple_phase
    p[_P_RIP_N] = plant.ripple_periods
    return p


@_inline
def _trig(q, cs):  # pragma: no cover - compiled
    """cs[0] = cos q, cs[1] = sin q (computed once per joint state)."""
    for i in range(4):
        cs[0, i] = math.cos(q[i])
        cs[1, i] = math.sin(q[i])


@_inline
def _geometry(prm, cs, x, a, dA, K, phi, adA, ad2A):  # pragma: no cover - compiled
    """a_i = D_i - A_i, dA_i/dq_i, K = (dPhi/dx)/2, Phi, a.A', a.A''; returns max |Phi|."""
    R, r, L1 = prm[_P_R], prm[_P_RP], prm[_P_L1]
    L2sq = prm[_P_L2] * prm[_P_L2]
    worst = 0.0
    for i in range(4):
        ca, sa, lev = prm[_P_COS + i], prm[_P_SIN + i], prm[_P_LEV + i]
        cq, sq = cs[0, i], cs[1, i]
        rad = R + L1 * cq
        ax = x[0] + r * ca - rad * ca
        ay = x[1] + r * sa + lev * x[3] - rad * sa
        az = x[2] + L1 * sq
        a[i, 0], a[i, 1], a[i, 2] = ax, ay, az
        d0, d1, d2 = -L1 * sq * ca, -L1 * sq * sa, -L1 * cq
        dA[i, 0], dA[i, 1], dA[i, 2] = d0, d1, d2
        adA[i] = ax * d0 + ay * d1 + az * d2
        ad2A[i] = L1 * (sq * az - cq * (ca * ax + sa * ay))
        K[i, 0], K[i, 1], K[i, 2], K[i, 3] = ax, ay, az, ay * lev
        f = ax * ax + ay * ay + az * az - L2sq
        phi[i] = f
        worst = max(worst, abs(f))
    return worst


@_inline
def _lu4(K, piv):  # pragma: no cover - compiled
    """In-place LU with partial pivoting of a 4x4; False if a pivot is below _SINGULAR."""
    for k in range(4):
        p, big = k, abs(K[k, k])
        for i in range(k + 1, 4):
            if abs(K[i, k]) > big:
                p, big = i, abs(K[i, k])
        if not big > _SINGULAR:  # also catches NaN
            return False
        piv[k] = p
        if p != k:
            for j in range(4):
                K[k, j], K[p, j] = K[p, j], K[k, j]
        inv = 1.0 / K[k, k]
        for i in range(k + 1, 4):
            f = K[i, k] * inv
            K[i, k] = f
            for j in range(k + 1, 4):
                K[i, j] -= f * K[k, j]
    return True


@_inline
def _lu_solve4(LU, piv, b):  # pragma: no cover - compiled
    """Solve (LU) y = b in place."""
    for k in range(4):
        p = piv[k]
        if p != k:
            b[k], b[p] = b[p], b[k]
    for i in range(1, 4):
        s = b[i]
        for j in range(i):
            s -= LU[i, j] * b[j]
        b[i] = s
    for i in range(3, -1, -1):
        s = b[i]
        for j in range(i + 1, 4):
            s -= LU[i, j] * b[j]
        b[i] = s / LU[i, i]


@_inline
def _second_order(prm, dA, ad2A, jx, LU, piv, v, xv, out):  # pragma: no cover - compiled
    """xv = J_x v and out = K^-1 (a.A'' v^2 - |a_dot|^2): with v = q_dot, out = J_x_dot q_dot,
    the exact second-derivative term of the closure equations (kinematics.joint_accelerations)."""
    for k in range(4):
        xv[k] = jx[k, 0] * v[0] + jx[k, 1] * v[1] + jx[k, 2] * v[2] + jx[k, 3] * v[3]
    for i in range(4):
        ex = xv[0] - dA[i, 0] * v[i]
        ey = xv[1] + prm[_P_LEV + i] * xv[3] - dA[i, 1] * v[i]
        ez = xv[2] - dA[i, 2] * v[i]
        out[i] = ad2A[i] * v[i] * v[i] - (ex * ex + ey * ey + ez * ez)
    _lu_solve4(LU, piv, out)


@_inline
def _predict(prm, dA, ad2A, jx, LU, piv, dqh, xv, xs, x):  # pragma: no cover - compiled
    """x += J_x dqh + 1/2 (second-order term): the Taylor predictor of x(q + dqh)."""
    _second_order(prm, dA, ad2A, jx, LU, piv, dqh, xv, xs)
    for k in range(4):
        x[k] += xv[k] + 0.5 * xs[k]


@_inline
def _dynamics(
    prm, q, cs, dq, tau, f, adA, dA, ad2A, LU, piv, jx, m, xd, xb, w, rhs, slope
):  # pragma: no cover - compiled
    """Eq (5) at one robot's state, from _geometry's output and the LU of K.

    Fills J_x, rhs = tau - tau_f - C q_dot - G + J_x^T (F, 0), the lower triangle of M and the
    friction slope D = d tau_f / d q_dot (diagonal). tau_f mirrors PlantConfig.friction_torque:
    coulomb tanh(dq / v_s) + viscous dq + ripple A sin(N q + phi).
    """
    for j in range(4):  # J_x = K^-1 diag(a.A')
        for k in range(4):
            w[k] = 0.0
        w[j] = adA[j]
        _lu_solve4(LU, piv, w)
        for k in range(4):
            jx[k, j] = w[k]
    _second_order(prm, dA, ad2A, jx, LU, piv, dq, xd, xb)  # xb = J_x_dot q_dot
    mt, c, ith = prm[_P_MT], prm[_P_C], prm[_P_ITH]
    # w = M_x xb + (0, 0, m g, 0) - (F, 0)
    w[0] = mt * xb[0] - f[0]
    w[1] = mt * xb[1] + c * xb[3] - f[1]
    w[2] = mt * xb[2] + prm[_P_MTG] - f[2]
    w[3] = c * xb[1] + ith * xb[3]
    vs, nrip = prm[_P_VS], prm[_P_RIP_N]
    for i in range(4):
        bias = -prm[_P_GARM] * cs[0, i]
        for k in range(4):
            bias += jx[k, i] * w[k]
        cou, vis = prm[_P_COU + i], prm[_P_VIS + i]
        th = math.tanh(dq[i] / vs) if cou != 0.0 else 0.0
        rhs[i] = tau[i] - bias - cou * th - vis * dq[i]
        amp = prm[_P_RIP_A + i]
        if nrip != 0.0 and amp != 0.0:
            rhs[i] -= amp * math.sin(nrip * q[i] + prm[_P_RIP_PH + i])
        slope[i] = cou / vs * (1.0 - th * th) + vis
        for j in range(i + 1):  # M = I_arm 1 + J_x^T M_x J_x
            s = mt * (jx[0, i] * jx[0, j] + jx[1, i] * jx[1, j] + jx[2, i] * jx[2, j])
            s += c * (jx[1, i] * jx[3, j] + jx[3, i] * jx[1, j]) + ith * jx[3, i] * jx[3, j]
            m[i, j] = s
        m[i, i] += prm[_P_IARM]


@_inline
def _cholesky(m, shift, slope, L):  # pragma: no cover - compiled
    """L = chol(M + shift * diag(slope)) from M's lower triangle (L may be m); False if not SPD."""
    for j in range(4):
        s = m[j, j] + shift * slope[j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:  # also catches NaN
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, 4):
            t = m[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return True


@_inline
def _chol_solve(L, b):  # pragma: no cover - compiled
    """Solve L L^T y = b in place."""
    for i in range(4):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(3, -1, -1):
        s = b[i]
        for k in range(i + 1, 4):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@_inline
def _newton(prm, cs, x, a, dA, K, phi, adA, ad2A, piv):  # pragma: no cover - compiled
    """FK, eq (4): Newton on eq (1) from x (in place). On success the geometry buffers hold
    the converged state (the next step's starting point); returns OK or FK_FAILED."""
    for it in range(FK_MAX_ITER + 1):
        if _geometry(prm, cs, x, a, dA, K, phi, adA, ad2A) <= prm[_P_TOL]:
            return OK
        if it == FK_MAX_ITER or not _lu4(K, piv):
            break
        _lu_solve4(K, piv, phi)  # K = (dPhi/dx) / 2
        for k in range(4):
            x[k] -= 0.5 * phi[k]
    return FK_FAILED


@_jit
def _step_kernel(
    prm, q, dq, x, trig, tau, fext, h, substeps, method, status, ws, piv
):  # pragma: no cover - compiled
    """Advance every robot with status OK by ``substeps`` steps of h (EULER or ROS2).

    ``trig`` (N, 2, 4) caches cos q and sin q of every robot. All scratch arrays are views of
    ``ws`` made once per call: no per-robot allocation or reference counting.
    """
    a, dA, K, jx, m, m2, L = ws[0:4], ws[4:8], ws[8:12], ws[12:16], ws[16:20], ws[20:24], ws[24:28]
    cs = ws[28:30]
    phi, adA, ad2A, xd, xb, w = ws[30], ws[31], ws[32], ws[33], ws[34], ws[35]
    rhs, slope, dqh, xv, xs = ws[36], ws[37], ws[38], ws[39], ws[40]
    qn, dqn, xn, tn, fn = ws[41], ws[42], ws[43], ws[44], ws[45]
    f0, d0, k1, v0, u = ws[46], ws[47], ws[48], ws[49], ws[50]
    gh = _ROS2_GAMMA * h
    failed = 0
    for n in range(q.shape[0]):
        if status[n] != OK:
            failed += 1
            continue
        for i in range(4):
            qn[i], dqn[i], xn[i], tn[i] = q[n, i], dq[n, i], x[n, i], tau[n, i]
            cs[0, i], cs[1, i] = trig[n, 0, i], trig[n, 1, i]
        for i in range(3):
            fn[i] = fext[n, i]
        _geometry(prm, cs, xn, a, dA, K, phi, adA, ad2A)
        st = OK
        for _ in range(substeps):
            if not _lu4(K, piv):
                st = SINGULAR
                break
            _dynamics(prm, qn, cs, dqn, tn, fn, adA, dA, ad2A, K, piv, jx, m, xd, xb, w, rhs, slope)
            if method == EULER:
                # semi-implicit Euler, friction linearly implicit: (M + h D) ddq = rhs
                if not _cholesky(m, h, slope, m):
                    st = SINGULAR
                    break
                _chol_solve(m, rhs)
                for i in range(4):
                    dqn[i] += h * rhs[i]
                    dqh[i] = h * dqn[i]
                    qn[i] += dqh[i]
            else:
                # ROS2: W = M + gamma h D; W k1 = f(y); W k2 = M f(y + h k1) / M' - 2 M k1
                if not _cholesky(m, gh, slope, L):
                    st = SINGULAR
                    break
                for i in range(4):
                    f0[i], d0[i], v0[i] = rhs[i], slope[i], dqn[i]
                    k1[i] = rhs[i]
                _chol_solve(L, k1)
                for i in range(4):  # the stage point y + h k1
                    dqh[i] = h * v0[i]
                    qn[i] += dqh[i]
                    dqn[i] = v0[i] + h * k1[i]
                _predict(prm, dA, ad2A, jx, K, piv, dqh, xv, xs, xn)
                _trig(qn, cs)
                st = _newton(prm, cs, xn, a, dA, K, phi, adA, ad2A, piv)
                if st != OK:
                    break
                if not _lu4(K, piv):
                    st = SINGULAR
                    break
                _dynamics(
                    prm, qn, cs, dqn, tn, fn, adA, dA, ad2A, K, piv, jx, m2, xd, xb, w, rhs, slope
                )
                if not _cholesky(m2, 0.0, slope, m2):
                    st = SINGULAR
                    break
                _chol_solve(m2, rhs)  # rhs = M_s^-1 f(y_s)
                for i in range(4):
                    s = -2.0 * (f0[i] - gh * d0[i] * k1[i])  # -2 M k1
                    for j in range(4):
                        s += (m[i, j] if j <= i else m[j, i]) * rhs[j]
                    u[i] = s
                _chol_solve(L, u)  # k2
                for i in range(4):
                    dqn[i] = v0[i] + h * (1.5 * k1[i] + 0.5 * u[i])
                    dqh[i] = 0.5 * h * h * k1[i]  # q_{n+1} - q_s
                    qn[i] += dqh[i]
            _predict(prm, dA, ad2A, jx, K, piv, dqh, xv, xs, xn)
            _trig(qn, cs)
            st = _newton(prm, cs, xn, a, dA, K, phi, adA, ad2A, piv)
            if st != OK:
                break
            for i in range(4):
                if not (math.isfinite(qn[i]) and math.isfinite(dqn[i])):
                    st = NON_FINITE
            if st != OK:
                break
        for i in range(4):
            q[n, i], dq[n, i], x[n, i] = qn[i], dqn[i], xn[i]
            trig[n, 0, i], trig[n, 1, i] = cs[0, i], cs[1, i]
        if st != OK:
            status[n] = st
            failed += 1
    return failed


# ---- N robots stepped together --------------------------------------------------------------


def _default_friction(plant: PlantConfig) -> bool:
    """True when the plant uses PlantConfig's own friction law (the one the kernel mirrors)."""
    return type(plant).friction_torque is PlantConfig.friction_torque


def plant_friction(
    plant: PlantConfig, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq (5)'s tau_f (N, 4) and its slope d tau_f / d dq (N, 4) for a batch of robots.

    PlantConfig's law, vectorized: coulomb tanh(dq / v_s) + viscous dq + A sin(N q + phi).
    A plant that overrides ``friction_torque`` is asked robot by robot, with slope 0.
    """
    if not _default_friction(plant):
        tau_f = np.stack([plant.friction_torque(qi, dqi) for qi, dqi in zip(q, dq, strict=True)])
        return tau_f, np.zeros_like(dq)
    cou, vis = np.asarray(plant.coulomb), np.asarray(plant.viscous)
    th = np.tanh(dq / plant.stribeck_velocity)
    tau_f = cou * th + vis * dq
    if plant.ripple_periods:
        tau_f = tau_f + np.asarray(plant.ripple_amplitude) * np.sin(
            plant.ripple_periods * q + np.asarray(plant.ripple_phase)
        )
    return tau_f, cou / plant.stribeck_velocity * (1.0 - th * th) + vis


class AnalyticBatch:
    """N independent robots with the same plant, integrated together by eq (5).

    Integrators (``integrator``), each at h = control_dt / substeps:

    - ``"euler"`` (default): semi-implicit (symplectic) Euler, dq first, then q with the new dq;
      the friction slope D is taken linearly implicit, (M + h D) q_ddot = rhs;
    - ``"ros2"``: the 2-stage, 2nd-order Rosenbrock-W method (Verwer et al. 1999) with
      W = M + (1 + 1/sqrt 2) h D: second order whatever D, L-stable in the friction. About 2x
      the cost of a batched Euler step; at 1 ms, 600-3600x more accurate without friction,
      ~6x with stiff Coulomb friction (measured over 0.5 s against a fine-step reference).

    After every (sub)step the platform pose x of each robot is found by Newton on eq (1) from
    the second-order Taylor prediction x + J_x dq_h + 1/2 (J_x_dot dq_h) (one iteration in
    practice). Torques and the external force are held over a control period.

    ``strict`` (default): a robot that diverges (singular pose, FK failure, non-finite state)
    raises :class:`PhysicsError`. Otherwise its ``status`` is set and it is frozen until reset.
    ``use_numba`` (default: when available) picks the compiled kernel or the numpy path; a plant
    that overrides ``friction_torque`` always takes the numpy path, with its friction explicit.
    """

    def __init__(
        self,
        plant: PlantConfig,
        n: int,
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        integrator: str = "euler",
        use_numba: bool | None = None,
        strict: bool = True,
    ) -> None:
        if not control_dt > 0.0:
            raise ValueError(f"control_dt must be > 0 s, got {control_dt!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
        if use_numba and not HAVE_NUMBA:
            raise ValueError("use_numba=True but numba is unavailable (or DELTA4_NUMBA=0)")
        self.plant = plant
        self.n = int(n)
        self.control_dt = float(control_dt)
        self.substeps = int(substeps)
        self.h = self.control_dt / self.substeps
        self.integrator = integrator
        self._method = INTEGRATORS[integrator]
        self.strict = strict
        use = HAVE_NUMBA if use_numba is None else use_numba
        self.use_numba = bool(use) and _default_friction(plant)
        self._desc = plant.description
        self._lm = lumped_model(self._desc)
        self._prm = kernel_parameters(plant)
        self._q = np.zeros((self.n, 4))
        self._dq = np.zeros((self.n, 4))
        self._x = np.zeros((self.n, 4))
        self._trig = np.zeros((self.n, 2, 4))  # cos q, sin q: the kernel's cache
        self._tau = np.zeros((self.n, 4))
        self._fext = np.zeros((self.n, 3))
        self._status = np.full(self.n, NON_FINITE, dtype=np.int8)  # not reset yet
        self._ws = np.zeros((_WS_ROWS, 4))
        self._piv = np.zeros(4, dtype=np.int64)
        self.steps = 0
        self.reset(np.broadcast_to(kinematics.inverse(self._desc, self._desc.home_pose), (n, 4)))

    # -- state ----------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        """Joint angles (N, 4), rad (a read-only view)."""
        return _readonly(self._q)

    @property
    def dq(self) -> np.ndarray:
        """Joint velocities (N, 4), rad/s (a read-only view)."""
        return _readonly(self._dq)

    @property
    def x(self) -> np.ndarray:
        """Platform poses (N, 4) = (X, Y, Z, theta) (a read-only view)."""
        return _readonly(self._x)

    @property
    def status(self) -> np.ndarray:
        """Per-robot status (N,): OK, FK_FAILED, SINGULAR or NON_FINITE (a read-only view)."""
        return _readonly(self._status)

    @property
    def t(self) -> float:
        """Time since the last full reset, s."""
        return self.steps * self.control_dt

    def reset(
        self,
        q: np.ndarray,
        dq: np.ndarray | float | None = None,
        pose: np.ndarray | None = None,
        indices: np.ndarray | None = None,
    ) -> None:
        """Set (q, dq) of all robots, or of ``indices`` only. ``pose`` is a guess (default: the
        home pose) refined by FK on the plant's own geometry, so the loops close exactly even
        when the plant's description differs from the caller's. A full reset zeroes the time."""
        idx = np.arange(self.n) if indices is None else np.asarray(indices, dtype=np.int64)
        shape = (len(idx), 4)
        q = np.broadcast_to(np.asarray(q, dtype=float), shape)
        dq = np.broadcast_to(np.asarray(0.0 if dq is None else dq, dtype=float), shape)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise ValueError("reset: q and dq must be finite")
        guess = self._desc.home_pose if pose is None else pose
        guess = np.broadcast_to(np.asarray(guess, dtype=float), shape)
        try:
            x, _ = kinematics.forward(self._desc, q, guess, tol=FK_TOL, max_iter=50)
        except KinematicsError as exc:
            raise ValueError(f"reset: no platform pose closes the loops at q: {exc}") from None
        self._q[idx], self._dq[idx], self._x[idx] = q, dq, x
        self._trig[idx, 0], self._trig[idx, 1] = np.cos(q), np.sin(q)
        self._status[idx] = OK
        if indices is None:
            self.steps = 0

    # -- stepping -----------------------------------------------------------------------------
    def step(self, tau: np.ndarray, f_ext: np.ndarray | None = None) -> None:
        """Apply joint torques ``tau`` (N, 4) N m and an optional force ``f_ext`` (N, 3) N on
        each platform centre, for one control period."""
        self._tau[...] = tau
        if f_ext is None:
            self._fext.fill(0.0)
        else:
            self._fext[...] = f_ext
        if self.use_numba:
            failed = _step_kernel(
                self._prm,
                self._q,
                self._dq,
                self._x,
                self._trig,
                self._tau,
                self._fext,
                self.h,
                self.substeps,
                self._method,
                self._status,
                self._ws,
                self._piv,
            )
        else:
            failed = self._numpy_step()
        self.steps += 1
        if failed and self.strict:
            self._raise()

    def _raise(self) -> None:
        bad = np.flatnonzero(self._status != OK)
        i = int(bad[0])
        raise PhysicsError(
            f"analytic backend: robot {i} of {self.n}: {_STATUS_TEXT[int(self._status[i])]} "
            f"at t = {self.t:.4g} s (q = {np.degrees(self._q[i]).round(2).tolist()} deg); "
            f"{len(bad)} robot(s) failed"
        )

    # -- the pure-numpy path (the same integrators, built on delta4_env.kinematics) ----------
    def _np_dynamics(self, q, dq, x, tau, fext):
        """J_x, rhs = tau - tau_f - bias + J_x^T (F, 0), M and the friction slope D."""
        desc, lm, plant = self._desc, self._lm, self.plant
        jx = _task_jacobian(desc, q, x)
        w = _pose_bias(desc, x, q, dq, jx) @ lm.platform_mass_matrix.T
        w[:, 2] += lm.platform_mass * GRAVITY
        w[:, :3] -= fext
        bias = -lm.arm_gravity * np.cos(q) + np.einsum("nki,nk->ni", jx, w)
        m = np.einsum("nki,kl,nlj->nij", jx, lm.platform_mass_matrix, jx)
        m += lm.arm_inertia * np.eye(4)
        tau_f, slope = plant_friction(plant, q, dq)
        return jx, tau - bias - tau_f, m, slope

    def _np_advance(self, q, x, jx, dqh):
        """x(q + dqh): Taylor predictor, then Newton on eq (1) per robot; (x, converged)."""
        desc = self._desc
        x = x + np.einsum("nij,nj->ni", jx, dqh) + 0.5 * _pose_bias(desc, x, q, dqh, jx)
        q = q + dqh
        for it in range(FK_MAX_ITER + 1):
            phi = kinematics.closure_residual(desc, x, q)
            done = np.all(np.abs(phi) <= FK_TOL, axis=-1)  # NaN: not done
            if it == FK_MAX_ITER or np.all(done):
                break
            todo = ~done
            jxc, _ = kinematics.constraint_jacobians(desc, x[todo], q[todo])
            x[todo] -= _solve(jxc, phi[todo])
        return x, done

    def _np_substep(self, q, dq, x, tau, fext):
        """One (sub)step of the active robots; returns (q, dq, x, status)."""
        h = self.h
        if self._method == EULER:
            jx, rhs, m, slope = self._np_dynamics(q, dq, x, tau, fext)
            dq = dq + h * _solve(m + h * _diag(slope), rhs)
            x, fk_ok = self._np_advance(q, x, jx, h * dq)
            q = q + h * dq
        else:
            gh = _ROS2_GAMMA * h
            jx, rhs, m, slope = self._np_dynamics(q, dq, x, tau, fext)
            w = m + gh * _diag(slope)
            k1 = _solve(w, rhs)
            qs, dqs = q + h * dq, dq + h * k1
            xs, fk_ok = self._np_advance(q, x, jx, h * dq)
            jxs, rhss, ms, _ = self._np_dynamics(qs, dqs, xs, tau, fext)
            r2 = np.einsum("nij,nj->ni", m, _solve(ms, rhss)) - 2.0 * (rhs - gh * slope * k1)
            dq = dq + h * (1.5 * k1 + 0.5 * _solve(w, r2))
            x, fk_ok2 = self._np_advance(qs, xs, jxs, 0.5 * h * h * k1)
            q = qs + 0.5 * h * h * k1
            fk_ok &= fk_ok2
        finite = np.all(np.isfinite(q), axis=-1) & np.all(np.isfinite(dq), axis=-1)
        status = np.where(finite, np.where(fk_ok, OK, FK_FAILED), NON_FINITE).astype(np.int8)
        return q, dq, x, status

    def _numpy_step(self) -> int:
        idx = np.flatnonzero(self._status == OK)
        with np.errstate(all="ignore"):
            for _ in range(self.substeps):
                if idx.size == 0:
                    break
                q, dq, x, st = self._np_substep(
                    self._q[idx], self._dq[idx], self._x[idx], self._tau[idx], self._fext[idx]
                )
                self._q[idx], self._dq[idx], self._x[idx], self._status[idx] = q, dq, x, st
                idx = idx[st == OK]
            self._trig[:, 0], self._trig[:, 1] = np.cos(self._q), np.sin(self._q)
        return int(np.sum(self._status != OK))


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


# ---- the Backend ----------------------------------------------------------------------------


class AnalyticBackend(Backend):
    """One robot integrated by the analytic eq (5) model (see :class:`AnalyticBatch`).

    The lumped-mass model lives in joint coordinates with the platform pose solved from eq (1)
    at every step, so the kinematic loops are closed by construction: ``closure_error`` is 0.0
    (the FK residual is kept below FK_TOL, a gap of ~1e-13 m). The plant's external force acts
    on the platform centre, sampled at the start of each control period and held over it.
    """

    name = "analytic"
    simulated = True

    def __init__(
        self,
        plant: PlantConfig,
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        integrator: str = "euler",
    ) -> None:
        super().__init__(control_dt)
        self.plant = plant
        self._batch = AnalyticBatch(plant, 1, control_dt, substeps, integrator=integrator)
        self._force = plant.external_force
        self._has_force = any(self._force.force)

    def reset(self, q: np.ndarray, dq: np.ndarray, pose: np.ndarray) -> None:
        q, dq, pose = (np.asarray(v, dtype=float) for v in (q, dq, pose))
        for label, v in (("q", q), ("dq", dq), ("pose", pose)):
            if v.shape != (4,):
                raise ValueError(f"reset: {label} must have shape (4,), got {v.shape}")
        self._batch.reset(q[None], dq[None], pose[None])

    def step(self, tau: np.ndarray) -> None:
        b = self._batch
        f = self._force.at(b.t) if self._has_force else None
        b.step(np.reshape(tau, (1, 4)), None if f is None else f[None])

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._batch._q[0].copy(), self._batch._dq[0].copy()

    def platform_pose(self) -> np.ndarray:
        """The plant's platform pose (X, Y, Z, theta), a fresh array."""
        return self._batch._x[0].copy()

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return self._batch.t

    def closure_error(self) -> float | None:
        return 0.0

    def close(self) -> None:
        """Nothing to release (no process, no files)."""


# ---- timing ---------------------------------------------------------------------------------


def benchmark(
    n: int = 256, steps: int = 2000, integrator: str = "euler", use_numba: bool | None = None
) -> dict[str, float]:
    """Single-backend step time (us) and batched robot-steps/s, near the home pose."""
    import time

    desc = load_description()
    plant = PlantConfig(desc, coulomb=(0.05,) * 4, viscous=(0.01,) * 4)
    x0 = np.asarray(desc.home_pose, dtype=float)
    q0 = kinematics.inverse(desc, x0)
    be = AnalyticBackend(plant, integrator=integrator)
    be._batch.use_numba = be._batch.use_numba if use_numba is None else use_numba
    g = gravity_torque(desc, q0, x0)
    be.reset(q0, np.zeros(4), x0)
    be.step(g)  # compile (or load from numba's cache)
    best_single = np.inf
    for _ in range(3):
        be.reset(q0, np.zeros(4), x0)
        t = time.perf_counter()
        for _ in range(steps):
            be.step(g)
        best_single = min(best_single, (time.perf_counter() - t) / steps)
    rng = np.random.default_rng(0)
    poses = x0 + rng.uniform(-1.0, 1.0, (n, 4)) * [0.05, 0.05, 0.03, 0.2]
    q = kinematics.inverse(desc, poses)
    tau = gravity_torque(desc, q, poses)
    batch = AnalyticBatch(plant, n, integrator=integrator, use_numba=use_numba)
    best_batch = np.inf
    for _ in range(3):
        batch.reset(q, 0.0, poses)
        t = time.perf_counter()
        for _ in range(max(1, steps // 4)):
            batch.step(tau)
        best_batch = min(best_batch, (time.perf_counter() - t) / (n * max(1, steps // 4)))
    return {"single_step_us": best_single * 1e6, "batch_robot_steps_per_s": 1.0 / best_batch}


def batched_steps_per_second(n: int = 256, steps: int = 500, integrator: str = "euler") -> float:
    """Robot-steps/s of one :class:`AnalyticBatch` of ``n`` robots on one core (delta4 perf)."""
    return benchmark(n, steps, integrator)["batch_robot_steps_per_s"]


if __name__ == "__main__":  # pragma: no cover
    from delta4_env.backends import analytic as _self  # the importable module, numba's cache

    for _method in ("euler", "ros2"):
        _r = _self.benchmark(integrator=_method)
        print(
            f"{_method}: one AnalyticBackend.step {_r['single_step_us']:.2f} us, "
            f"AnalyticBatch N=256 {_r['batch_robot_steps_per_s']:.3g} robot-steps/s "
            f"(numba: {_self.HAVE_NUMBA})"
        )
