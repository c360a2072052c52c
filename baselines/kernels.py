"""The paper's laws as compiled kernels: the one implementation of their arithmetic.

Each function works on batches (n, 4) (one row per environment) with per-joint gains (4,); the
classes of :mod:`baselines.pid`, :mod:`baselines.smc` and :mod:`baselines.coupling` hold the
gains, the state and the validation, and call these. :func:`predict_one` strings them together
for the 1 kHz loop's single observation in one call (~2 us instead of ~50 us of numpy calls).
The equations, in the project's conventions (:mod:`baselines.controller`):

- cross-coupling (eqs 7-11), :func:`cross_coupled`: delta e = 2 e_i - e_{i-1} - e_{i+1},
  I <- I + (delta e) dt, e* = e + beta I, e*_dot = e_dot + beta delta e, ff = beta delta e_dot;
- PID (eqs 12-13), :func:`pid_law`: I <- I + x dt, u = Kp x + KI I + KD (x_dot T);
- SMC (eqs 14-20, 25-31 in e = q_d - q), :func:`smc_law`: s = lambda x + x_dot T,
  u = lambda x_dot T + (q_ddot_d + ff) T^2 + k s + eta sw(s), sw = sign or sat(s / phi).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from delta4_env import observation
from delta4_env._numba_cache import guard

guard(__file__, observation.__file__)  # predict_one compiles the observation layout in

#: Law identifiers of :func:`predict_one`.
PID_LAW, SMC_LAW = 0, 1
_DEG = 180.0 / math.pi
_Q, _DQ, _QR, _DQR, _DDQR = (
    observation.Q0,
    observation.DQ0,
    observation.Q_REF0,
    observation.DQ_REF0,
    observation.DDQ_REF0,
)
_SIZE = observation.SIZE


@njit(cache=True)
def laplacian_rows(e: np.ndarray) -> np.ndarray:
    """delta e = rho H e (eq 10) per row of (n, 4): (delta e)_i = 2 e_i - e_{i-1} - e_{i+1}."""
    n = e.shape[0]
    out = np.empty((n, 4))
    for r in range(n):
        for i in range(4):
            out[r, i] = 2.0 * e[r, i] - e[r, (i + 3) % 4] - e[r, (i + 1) % 4]
    return out


@njit(cache=True)
def cross_coupled(
    e: np.ndarray, de: np.ndarray, integral: np.ndarray, beta: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(e*, e*_dot, beta delta e_dot, new integral) of eqs 10-11; the ring is 1-2-3-4-1."""
    n = e.shape[0]
    d_e = laplacian_rows(e)
    d_de = laplacian_rows(de)
    e_star = np.empty((n, 4))
    de_star = np.empty((n, 4))
    ff = np.empty((n, 4))
    new = np.empty((n, 4))
    for r in range(n):
        for i in range(4):
            total = integral[r, i] + d_e[r, i] * dt  # rectangle rule, updated before use
            new[r, i] = total
            e_star[r, i] = e[r, i] + beta[i] * total  # eq 10
            de_star[r, i] = de[r, i] + beta[i] * d_e[r, i]  # eq 11
            ff[r, i] = beta[i] * d_de[r, i]  # the known part of e*_ddot (eqs 27, 29, 31)
    return e_star, de_star, ff, new


@njit(cache=True)
def pid_law(
    x: np.ndarray,
    dx: np.ndarray,
    integral: np.ndarray,
    dt: float,
    kp: np.ndarray,
    ki: np.ndarray,
    kd: np.ndarray,
    time_unit: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(u, new integral) of eq 12 (x = e) or eq 13 (x = e*)."""
    n = x.shape[0]
    u = np.empty((n, 4))
    new = np.empty((n, 4))
    for r in range(n):
        for i in range(4):
            total = integral[r, i] + x[r, i] * dt
            new[r, i] = total
            u[r, i] = kp[i] * x[r, i] + ki[i] * total + kd[i] * (dx[r, i] * time_unit)
    return u, new


@njit(cache=True)
def sliding_surface(x: np.ndarray, dx: np.ndarray, lam: np.ndarray, time_unit: float) -> np.ndarray:
    """s = lambda x + x_dot T (eq 14 / eq 25, in e = q_d - q: s = -s_p)."""
    n = x.shape[0]
    s = np.empty((n, 4))
    for r in range(n):
        for i in range(4):
            s[r, i] = lam[i] * x[r, i] + dx[r, i] * time_unit
    return s


@njit(cache=True)
def smc_law(
    x: np.ndarray,
    dx: np.ndarray,
    ff: np.ndarray,
    ddq_d: np.ndarray,
    lam: np.ndarray,
    k: np.ndarray,
    eta: np.ndarray,
    time_unit: float,
    boundary_layer: float,
) -> np.ndarray:
    """u of eq 20 / eq 31 (signs for e = q_d - q); ``boundary_layer`` <= 0: sign(s)."""
    s = sliding_surface(x, dx, lam, time_unit)
    t2 = time_unit * time_unit
    n = x.shape[0]
    u = np.empty((n, 4))
    for r in range(n):
        for i in range(4):
            # eq 18 / 29: the equivalent control; eq 19 / 30: the switching term
            u_eq = lam[i] * (dx[r, i] * time_unit) + (ddq_d[r, i] + ff[r, i]) * t2 + k[i] * s[r, i]
            if boundary_layer > 0.0:
                sw = min(1.0, max(-1.0, s[r, i] / boundary_layer))
            else:
                sw = np.sign(s[r, i])
            u[r, i] = u_eq + eta[i] * sw
    return u


@njit(cache=True)
def predict_one(
    obs: np.ndarray,
    law_state: np.ndarray,
    source_state: np.ndarray,
    coupled: bool,
    beta: np.ndarray,
    law: int,
    g1: np.ndarray,
    g2: np.ndarray,
    g3: np.ndarray,
    dt: float,
    time_unit: float,
    boundary_layer: float,
    full_scale_volts: float,
    full_scale_fraction: float,
) -> tuple[np.ndarray, bool]:
    """One observation (SIZE,) -> (float32 action (4,), finite): the controller's whole step.

    The states (1, 4) are updated in place (PID: ``law_state`` = its integral; coupled:
    ``source_state`` = the cross-coupling integral). Gains: PID (kp, ki, kd), SMC (lam, k, eta).
    Nothing is updated when the observation holds a NaN or inf (``finite`` False).
    """
    action = np.zeros(4, dtype=np.float32)
    for j in range(_SIZE):
        if not math.isfinite(obs[j]):
            return action, False
    e = np.empty((1, 4))
    de = np.empty((1, 4))
    ddq_d = np.empty((1, 4))
    for i in range(4):
        e[0, i] = (obs[_QR + i] - obs[_Q + i]) * _DEG  # e = q_d - q (section 3.3), deg
        de[0, i] = (obs[_DQR + i] - obs[_DQ + i]) * _DEG
        ddq_d[0, i] = obs[_DDQR + i] * _DEG
    if coupled:
        x, dx, ff, new_source = cross_coupled(e, de, source_state, beta, dt)
        source_state[0, :] = new_source[0, :]
    else:
        x, dx, ff = e, de, np.zeros((1, 4))
    if law == PID_LAW:
        u, new_law = pid_law(x, dx, law_state, dt, g1, g2, g3, time_unit)
        law_state[0, :] = new_law[0, :]
    else:
        u = smc_law(x, dx, ff, ddq_d, g1, g2, g3, time_unit, boundary_layer)
    for i in range(4):  # u_to_action: the drive's input saturates at +-full scale volts
        volts = min(1.0, max(-1.0, u[0, i] / full_scale_volts))
        action[i] = volts * full_scale_fraction
    return action, True
