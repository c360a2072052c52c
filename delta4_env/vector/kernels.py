"""The env's step kernels over a batch of robots: robot by robot, the single env's own
arithmetic (:func:`delta4_env._kernels.command`, :func:`delta4_env._kernels.sense`,
:func:`delta4_env.actuators.actuate`), so that robot i of a batch is bit for bit the env.

Not cached on disk: numba's cache does not notice a change of the functions these call;
compiling takes ~1-2 s once per process (:func:`warm_up`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from delta4_env import _kernels, observation
from delta4_env.actuators import actuate


@njit(cache=False)
def command_batch(
    actions, fault_joint, fault_start, t, q_meas, dq_meas, params, active, clipped, raw, tau, flags
):
    """For each active robot i: :func:`_kernels.command_into` of its action (fault active from
    ``fault_start[i]`` at its own time ``t[i]``) into ``clipped[i]``, ``tau[i]`` and
    ``flags[i]`` (bit 0x100: the action was clipped; ``raw`` is scratch); inactive robots get
    zero torque. Returns the index of the first robot with a non-finite action, or -1."""
    bad = -1
    a = np.empty(4)
    for i in range(actions.shape[0]):
        if not active[i]:
            tau[i, :] = 0.0
            continue
        joint = fault_joint[i] if t[i] >= fault_start[i] else -1
        for j in range(4):
            a[j] = actions[i, j]
        status, f = _kernels.command_into(
            a, joint, q_meas[i], dq_meas[i], params[i], clipped[i], raw[i], tau[i]
        )
        if status == _kernels.STATUS_NONFINITE:
            if bad < 0:
                bad = i
            tau[i, :] = 0.0
            continue
        flags[i] = f | (0x100 if status == _kernels.FLAG_CLIPPED else 0)
    return bad


@njit(cache=False)
def sense_batch(
    q, dq, q_noise, dq_noise, q_meas, dq_meas, ref_rows, bounds, params, clipped, active, out
):
    """For each active robot: :func:`_kernels.sense_into` (closure gap 0: the analytic loops
    are closed) of its state against its reference row; writes the observation and signals
    into the ``out`` arrays, the measured state into ``q_meas``/``dq_meas`` (its own previous
    sample, which it replaces)."""
    obs, e, eps, e2, eps2, a2, code, joint = out
    for i in range(q.shape[0]):
        if not active[i]:
            continue
        e2[i], eps2[i], a2[i], code[i], joint[i] = _kernels.sense_into(
            q[i], dq[i], q_noise[i], dq_noise[i], q_meas[i], ref_rows[i], bounds, params[i], 0.0,
            clipped[i], obs[i], e[i], eps[i], q_meas[i], dq_meas[i],
        )  # fmt: skip


@njit(cache=False)
def drive_batch(tau, active, chain_on, primed, history, heads, lag, params):
    """The drive chain of every active robot whose chain is on, in place on ``tau``:
    :func:`delta4_env.actuators.actuate` with the robot's own ring ``history[i]``, head, lag
    state and parameters; on a robot's first call of an episode the chain is primed with its
    command (the drive has been holding it, as :class:`delta4_env.actuators.DriveChain`)."""
    for i in range(tau.shape[0]):
        if not (active[i] and chain_on[i]):
            continue
        if not primed[i]:
            for r in range(history.shape[1]):
                history[i, r, :] = tau[i]
            for j in range(4):
                lag[i, j] = params[i, 4 + j] * tau[i, j] + params[i, 8 + j]
            primed[i] = True
        out, heads[i] = actuate(tau[i].copy(), history[i], heads[i], lag[i], params[i])
        tau[i, :] = out


def signal_arrays(n: int) -> tuple[np.ndarray, ...]:
    """The ``out`` of :func:`sense_batch` for ``n`` robots: (obs, e, eps, e2, eps2, a2, code,
    joint)."""
    return (
        np.zeros((n, observation.SIZE), dtype=np.float32),
        np.zeros((n, 4)),
        np.zeros((n, 4)),
        np.zeros(n),
        np.zeros(n),
        np.zeros(n),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
    )


def warm_up() -> None:
    """Compile the loops now (one call each on dummy data)."""
    n = 1
    z = np.zeros((n, 4))
    size = observation.SIZE
    bounds = np.stack((np.full(size, -1.0, np.float32), np.full(size, 1.0, np.float32)))
    on = np.ones(n, np.bool_)
    sense_batch(
        z, z, z, z, z.copy(), z.copy(), np.zeros((n, observation.REF_SIZE)), bounds,
        np.array([[0.0, 0.0, 1.0, -1.0, 1.0]]), z, on, signal_arrays(n),
    )  # fmt: skip
    command_batch(
        np.zeros((n, 4)), np.array([-1]), np.array([math.inf]), np.zeros(n), z, z,
        np.array([[1.0, 1.0, 1.0, -1.0, 1.0, 1.0]]), on, z.copy(), z.copy(), z.copy(),
        np.zeros(n, np.int64),
    )  # fmt: skip
    drive_batch(
        z.copy(), on, on, np.zeros(n, np.bool_), np.zeros((n, 2, 4)), np.zeros(n, np.int64),
        z.copy(), np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]]),
    )  # fmt: skip
