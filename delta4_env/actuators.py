"""The drive chain between the MCU's torque command and the joint, on every backend.

A real rig does not deliver the commanded torque at once and exactly. Per drive i, with the
command c_k (N*m, after the safety layer) held over control period k of length T:

1. **transport delay** d >= 0 (computation, DAC, the drive's input sampling): the torque
   command the drive sees during period k is, with d = n T + f T (n whole periods, 0 <= f < 1),
   u_k = (1 - f) c_{k-n} + f c_{k-n-1} (its exact period average);
2. **analog chain tolerance**: v_k = g_i u_k + o_i (gain g_i, offset o_i N*m at zero command);
3. **torque response**: a first-order lag of time constant tau_d (the current loop), so over
   the period the joint receives the exact average of the lagged torque,
   tau_avg = v_k + (x_k - v_k) (tau_d / T) (1 - exp(-T / tau_d)), x_{k+1} = v_k + (x_k - v_k)
   exp(-T / tau_d), where x is the lag's state.

At an episode's start the drive is taken to have been holding the first command for a long time
(history and lag state primed with it): the rig reaches the start pose under closed loop, so
no start-up transient comes from the chain itself.

With d = 0, g = 1, o = 0, tau_d = 0 the chain is the identity and the env skips it. The
arithmetic is one numba kernel (:func:`actuate`); the state lives in :class:`DriveChain`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from delta4_env.disturbances import Disturbances

#: Longest transport delay (control periods) the chain holds.
MAX_DELAY_PERIODS = 50


@njit(cache=True)
def actuate(
    command: np.ndarray,
    history: np.ndarray,
    head: int,
    lag: np.ndarray,
    params: np.ndarray,
) -> tuple[np.ndarray, int]:
    """One period of the chain: returns (torque applied to the joints, new ring head).

    ``history`` (H, 4) ring of past commands with the newest at ``head``; ``lag`` (4,) the lag
    state, updated in place; ``params`` = [n, f, alpha, beta, g(4), o(4)] with
    alpha = exp(-T / tau_d) (0: no lag) and beta = (tau_d / T)(1 - alpha).
    """
    size = history.shape[0]
    head = (head + 1) % size
    for j in range(4):
        history[head, j] = command[j]
    n = int(params[0])
    f = params[1]
    alpha, beta = params[2], params[3]
    out = np.empty(4)
    now = (head - n) % size
    before = (head - n - 1) % size
    for j in range(4):
        u = (1.0 - f) * history[now, j] + f * history[before, j]
        v = params[4 + j] * u + params[8 + j]
        if alpha > 0.0:
            x = lag[j]
            out[j] = v + (x - v) * beta
            lag[j] = v + (x - v) * alpha
        else:
            out[j] = v
    return out, head


class DriveChain:
    """The per-episode state of the drive chain of a :class:`Disturbances` set."""

    def __init__(self, dist: Disturbances, control_dt: float) -> None:
        for name in ("drive_lag", "loop_delay"):
            value = getattr(dist, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a time >= 0 s, got {value!r}")
        periods = dist.loop_delay / control_dt
        if periods > MAX_DELAY_PERIODS:
            raise ValueError(
                f"loop_delay {dist.loop_delay:g} s exceeds {MAX_DELAY_PERIODS} control periods"
            )
        gain = np.asarray(dist.drive_gain, dtype=float)
        offset = np.asarray(dist.drive_offset, dtype=float)
        if gain.shape != (4,) or offset.shape != (4,):
            raise ValueError("drive_gain and drive_offset need one value per joint (4)")
        if not (np.all(np.isfinite(gain)) and np.all(gain >= 0) and np.all(np.isfinite(offset))):
            raise ValueError(
                f"drive gains must be finite and >= 0, offsets finite: {gain}, {offset}"
            )
        self.active = dist.has_drive_chain
        n = math.floor(periods + 1e-12)
        alpha = math.exp(-control_dt / dist.drive_lag) if dist.drive_lag > 0 else 0.0
        beta = dist.drive_lag / control_dt * (1.0 - alpha) if dist.drive_lag > 0 else 0.0
        self.params = np.concatenate([[n, periods - n, alpha, beta], gain, offset])
        self.history = np.zeros((n + 2, 4))
        self.lag = np.zeros(4)
        self.reset()

    def reset(self) -> None:
        """Start an episode: the next command primes the history and the lag state."""
        self.head = 0
        self._primed = False

    def __call__(self, command: np.ndarray) -> np.ndarray:
        """The torque (N*m) the joints receive over this period for ``command``."""
        if not self._primed:  # the drive has been holding the first command
            self.history[:] = command
            self.lag[:] = self.params[4:8] * command + self.params[8:12]
            self._primed = True
        out, self.head = actuate(command, self.history, self.head, self.lag, self.params)
        return out


def warm_up() -> None:
    """Load (or compile) the kernel now, not inside the first control period."""
    actuate(np.zeros(4), np.zeros((2, 4)), 0, np.zeros(4), np.zeros(12))
