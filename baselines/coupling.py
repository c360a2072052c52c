"""Ring matrices and the cross-coupling error of section 3.3 (eqs 7-11).

Conventions (fixed for the whole project):

- Tracking error e = q_d - q (section 3.3), in DEGREES inside the controllers.
- Joints form a ring 1-2-3-4-1. The shift P has (P e)_i = e_{i+1}, joint 4's neighbour is 1.
- H = I - P: synchronization error eps = H e, eps_i = e_i - e_{i+1} (eq 7).
- rho = I - P^T: (rho eps)_i = eps_i - eps_{i-1}, the term integrated in eqs 8-9.
- delta = rho H = H rho = 2I - P - P^T (eq 10; the paper's "eq (6) into eq (8)" means eq 7
  into eq 9): the Laplacian of the 4-ring, (delta e)_i = 2 e_i - e_{i-1} - e_{i+1}.
  Its eigenvalues are 0, 2, 2, 4, so delta is positive SEMI-definite, not positive definite
  as Remark 1 says: its null space is span(1, 1, 1, 1) ("all joints equally wrong"), which
  the plain tracking-error terms of the laws still drive to zero.

Cross-coupling error (beta per SECOND, it multiplies a time integral):

- e* = e + beta * integral_0^t delta e dw (eq 10),
- e*_dot = e_dot + beta delta e (eq 11),
- e*_ddot = e_ddot + beta delta e_dot; the known part beta delta e_dot is handed to the
  sliding-mode law as an extra acceleration feed-forward (eqs 27, 29, 31).

The integral is the component's only state, updated by the rectangle rule *before* use:
I <- I + (delta e) dt, then e* = e + beta I.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from baselines.controller import ErrorSignals, ErrorSource, PlainErrors
from baselines.kernels import cross_coupled, laplacian_rows

N_JOINTS = 4


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


#: Ring shift, (P e)_i = e_{i+1}; joint 4's neighbour is joint 1.
P: np.ndarray = _readonly(np.roll(np.eye(N_JOINTS), 1, axis=1))
#: eps = H e, eps_i = e_i - e_{i+1} (eq 7).
H: np.ndarray = _readonly(np.eye(N_JOINTS) - P)
#: (rho eps)_i = eps_i - eps_{i-1} (eq 9).
RHO: np.ndarray = _readonly(np.eye(N_JOINTS) - P.T)
#: delta = rho H = H rho = 2I - P - P^T, the ring Laplacian (eq 10).
DELTA: np.ndarray = _readonly(RHO @ H)


_NEXT = np.array([1, 2, 3, 0])  # index of joint i+1 (np.roll costs ~20 us a call: per step)


def sync_error(e: np.ndarray) -> np.ndarray:
    """eps = H e (eq 7), eps_i = e_i - e_{i+1}, for one error vector (4,) or a batch (n, 4).

    Computed element-wise (equal to H e, see tests) so that a row of a batch gives bit for bit
    the result of the same row alone.
    """
    e = np.asarray(e, dtype=np.float64)
    return e - e[..., _NEXT]


def laplacian(e: np.ndarray) -> np.ndarray:
    """delta e = rho H e (eq 10), (delta e)_i = 2 e_i - e_{i-1} - e_{i+1}; (4,) or (n, 4).

    Row by row (:func:`baselines.kernels.laplacian_rows`), so that a row of a batch gives bit
    for bit the result of the same row alone.
    """
    e = np.asarray(e, dtype=np.float64)
    return laplacian_rows(np.ascontiguousarray(e.reshape(-1, N_JOINTS))).reshape(e.shape)


class CrossCoupledErrors(ErrorSource):
    """The cross-coupled error source of SPID and SSMC (eqs 10-11).

    State ``"sync_integral"``: I = integral of delta e dt (deg*s), shape (n, 4).
    With beta = 0 it returns exactly (e, e_dot, 0), i.e. the plain error source.
    """

    state_keys = ("sync_integral",)

    def __init__(self, beta: np.ndarray) -> None:
        beta = np.asarray(beta, dtype=np.float64)
        if beta.shape != (N_JOINTS,) or not np.all(np.isfinite(beta)) or np.any(beta < 0):
            raise ValueError(f"beta must be 4 finite numbers >= 0, got {beta!r}")
        self.beta = beta

    def signals(
        self, state: Mapping[str, np.ndarray], e: np.ndarray, de: np.ndarray, dt: float
    ) -> tuple[ErrorSignals, dict[str, np.ndarray]]:
        """(e*, e*_dot, beta delta e_dot) and the advanced integral; ``state`` is not modified.
        ``e``, ``de`` (n, 4); the arithmetic is :func:`baselines.kernels.cross_coupled`."""
        e_star, de_star, ff, integral = cross_coupled(e, de, state["sync_integral"], self.beta, dt)
        return ErrorSignals(e_star, de_star, ff), {"sync_integral": integral}


def error_source_for(gains: object) -> ErrorSource:
    """The error source a gain set asks for: cross-coupled (eqs 10-11) when it has a ``beta``
    (SPID, SSMC), plain otherwise (PID, SMC). The synchronous laws are the plain ones on e*."""
    beta = getattr(gains, "beta", None)
    return PlainErrors() if beta is None else CrossCoupledErrors(np.asarray(beta, dtype=float))
