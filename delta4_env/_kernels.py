"""Per-step numba kernels of the environment's hot path.

A control step handles a handful of 4-vectors; as numpy calls that is ~60 calls of ~1 us each,
which was most of the step time (measured: 117 us of Python per 1 ms step against ~150 us of
physics). These kernels do the same arithmetic in one call each. The maths is documented where
it is used: :mod:`delta4_env.safety` (command limits) and :mod:`delta4_env.env` (observation,
reward of eq 7 errors, termination).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from delta4_env import friction, observation
from delta4_env._numba_cache import guard
from delta4_env.friction import joint_loss_torque
from delta4_env.observation import DQ0, E0, EPS0, Q0, Q_REF0, REF_SIZE, SIZE

guard(__file__, friction.__file__, observation.__file__)  # compiled-in layout and friction law

STATUS_NONFINITE = -1
FLAG_CLIPPED = 1
FLAG_TORQUE = 2
FLAG_POSITION = 4
FLAG_VELOCITY = 8

TERM_NONE = 0
TERM_NONFINITE = 1
TERM_CLOSURE = 2
TERM_JOINT_LIMIT = 3


@njit(cache=True)
def limit_command(
    tau: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    torque_limit: float,
    lower: float,
    upper: float,
    vmax: float,
) -> tuple[np.ndarray, int]:
    """Safety layer: saturate |tau|, drop torque pushing past a soft limit or above vmax.

    Returns (safe torque, flags) with flags FLAG_TORQUE | FLAG_POSITION | FLAG_VELOCITY, or
    flags = STATUS_NONFINITE (and zero torque) if any command is not finite. A non-finite
    measured q or dq gives zero torque with FLAG_POSITION | FLAG_VELOCITY.
    Positive torque increases q.
    """
    out = np.zeros(4)
    flags = 0
    for j in range(4):
        if not np.isfinite(tau[j]):
            return np.zeros(4), STATUS_NONFINITE
    for j in range(4):
        if not (np.isfinite(q[j]) and np.isfinite(dq[j])):  # no trustworthy state: no torque
            return np.zeros(4), FLAG_POSITION | FLAG_VELOCITY
    for j in range(4):
        t = tau[j]
        if t > torque_limit:
            t = torque_limit
            flags |= FLAG_TORQUE
        elif t < -torque_limit:
            t = -torque_limit
            flags |= FLAG_TORQUE
        if (t > 0.0 and q[j] > upper) or (t < 0.0 and q[j] < lower):
            t = 0.0
            flags |= FLAG_POSITION
        if (t > 0.0 and dq[j] > vmax) or (t < 0.0 and dq[j] < -vmax):
            t = 0.0
            flags |= FLAG_VELOCITY
        out[j] = t
    return out, flags


@njit(cache=True)
def action_to_torque(
    action: np.ndarray, peak: float, fault_joint: int, fault_scale: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Clip the normalized action to [-1, 1] (exactly the bound), scale to N*m, apply a fault.

    Returns (clipped action, torque, status): status FLAG_CLIPPED if any entry was clipped,
    STATUS_NONFINITE if any entry is NaN or inf. ``fault_joint`` < 0 means no active fault.
    """
    clipped = np.empty(4)
    tau = np.empty(4)
    status = 0
    for j in range(4):
        a = action[j]
        if not np.isfinite(a):
            return clipped, tau, STATUS_NONFINITE
        if a > 1.0:
            a = 1.0
            status = FLAG_CLIPPED
        elif a < -1.0:
            a = -1.0
            status = FLAG_CLIPPED
        clipped[j] = a
        tau[j] = a * peak
    if fault_joint >= 0:
        tau[fault_joint] *= fault_scale
    return clipped, tau, status


@njit(cache=True)
def measure(
    q: np.ndarray,
    dq: np.ndarray,
    q_noise: np.ndarray,
    dq_noise: np.ndarray,
    resolution: float,
    q_prev: np.ndarray,
    diff_dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Sensor model: q + noise rounded to the encoder resolution (if > 0); dq + noise, or, if
    ``diff_dt`` > 0, the backward difference (q_meas - q_prev) / diff_dt as an MCU computes it."""
    qm = q + q_noise
    if resolution > 0.0:
        qm = np.round(qm / resolution) * resolution
    if diff_dt > 0.0:
        return qm, (qm - q_prev) / diff_dt + dq_noise
    return qm, dq + dq_noise


@njit(cache=True)
def observe(
    q: np.ndarray,
    q_meas: np.ndarray,
    dq_meas: np.ndarray,
    ref_row: np.ndarray,
    obs_low: np.ndarray,
    obs_high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Observation (layout of :mod:`delta4_env.observation`, float32, clipped to its Box) from
    the measured state; the true tracking error e = q_ref - q, eps = H e (eq 7), and their
    squared norms |e|^2, |eps|^2 (rad^2). ``ref_row`` = [q_ref, dq_ref, ddq_ref]."""
    obs = np.empty(SIZE, dtype=np.float32)
    e = np.empty(4)
    eps = np.empty(4)
    em = np.empty(4)
    for j in range(4):
        e[j] = ref_row[j] - q[j]
        em[j] = ref_row[j] - q_meas[j]
    for j in range(4):
        n = (j + 1) % 4
        eps[j] = e[j] - e[n]
        obs[Q0 + j] = q_meas[j]
        obs[DQ0 + j] = dq_meas[j]
        obs[E0 + j] = em[j]
        obs[EPS0 + j] = em[j] - em[n]
    for j in range(REF_SIZE):
        obs[Q_REF0 + j] = ref_row[j]
    for j in range(SIZE):
        if not obs[j] >= obs_low[j]:  # also maps NaN to the lower bound
            obs[j] = obs_low[j]
        elif obs[j] > obs_high[j]:
            obs[j] = obs_high[j]
    e2 = 0.0
    eps2 = 0.0
    for j in range(4):
        e2 += e[j] * e[j]
        eps2 += eps[j] * eps[j]
    return obs, e, eps, e2, eps2


@njit(cache=True)
def termination(
    q: np.ndarray, dq: np.ndarray, closure: float, max_closure: float, lower: float, upper: float
) -> tuple[int, int]:
    """(code, joint): TERM_NONFINITE, TERM_CLOSURE (closure > max_closure) or TERM_JOINT_LIMIT."""
    for j in range(4):
        if not (np.isfinite(q[j]) and np.isfinite(dq[j])):
            return TERM_NONFINITE, j
    if not closure <= max_closure:
        return TERM_CLOSURE, -1
    for j in range(4):
        if q[j] < lower or q[j] > upper:
            return TERM_JOINT_LIMIT, j
    return TERM_NONE, -1


@njit(cache=True)
def command(
    action: np.ndarray,
    fault_joint: int,
    q_meas: np.ndarray,
    dq_meas: np.ndarray,
    params: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`action_to_torque` then :func:`limit_command`, in one call of the step.

    ``params`` = [peak, fault_scale, torque_limit, lower, upper, vmax] (packed: every argument
    of a numba call costs its own unboxing, and this runs every control period).
    """
    clipped, tau, status = action_to_torque(action, params[0], fault_joint, params[1])
    if status == STATUS_NONFINITE:
        return clipped, tau, status, 0
    safe, flags = limit_command(tau, q_meas, dq_meas, params[2], params[3], params[4], params[5])
    return clipped, safe, status, flags


@njit(cache=True)
def sense(
    q: np.ndarray,
    dq: np.ndarray,
    q_noise: np.ndarray,
    dq_noise: np.ndarray,
    q_prev: np.ndarray,
    ref_row: np.ndarray,
    bounds: np.ndarray,
    params: np.ndarray,
    closure: float,
    clipped: np.ndarray,
):
    """:func:`measure`, :func:`observe` and :func:`termination` in one call, plus |a|^2.

    ``bounds`` = the observation Box (2, SIZE); ``params`` = [resolution, diff_dt, max_closure,
    lower, upper]. Returns (obs, e, eps, |e|^2, |eps|^2, |a|^2, q_meas, dq_meas, term_code,
    term_joint).
    """
    qm, dqm = measure(q, dq, q_noise, dq_noise, params[0], q_prev, params[1])
    obs, e, eps, e2, eps2 = observe(q, qm, dqm, ref_row, bounds[0], bounds[1])
    code, joint = termination(q, dq, closure, params[2], params[3], params[4])
    a2 = 0.0
    for j in range(4):
        a2 += clipped[j] * clipped[j]
    return obs, e, eps, e2, eps2, a2, qm, dqm, code, joint


def warm_up() -> None:
    """Load (or compile) every step kernel now, not inside the first control period.

    Loading a cached numba kernel takes ~10-50 ms on first call: on hardware that alone trips the
    MCU's 5 ms watchdog between ``reset()`` and the first ``step()``.
    """
    z4 = np.zeros(4)
    zobs = np.zeros(SIZE, dtype=np.float32)
    command(z4, -1, z4, z4, np.array([1.0, 1.0, 1.0, -1.0, 1.0, 1.0]))
    bounds = np.stack((zobs - 1, zobs + 1))
    params = np.array([0.0, 0.0, 1.0, -1.0, 1.0])
    sense(z4, z4, z4, z4, z4, np.zeros(REF_SIZE), bounds, params, 0.0, z4)
    joint_loss_torque(z4, z4, np.ones(friction.SIZE))
