"""The on-board laws of the reference MCU: ``firmware/core/d4_law.c`` operation for operation
in float32, so that the Python and C MCUs stay byte-identical.

The equations are the paper's, as in ``baselines/`` (PID eq 12, SPID eq 13 on e* of eqs 10-11,
SMC eqs 14-20, SSMC eqs 25-31, all in e = q_d - q, degrees, u in volts); baselines computes
them in float64, this module and the firmware in float32 (``tests/test_firmware_laws.py``
measures the difference).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from delta4_env.backends.serial.law import LawParams
from delta4_env.backends.serial.protocol import Law

F32 = np.float32
DEG = F32(57.29577951308232)
ZERO = F32(0.0)
ONE = F32(1.0)


class LawState:
    """The integrals of d4_law_state_t."""

    def __init__(self) -> None:
        self.integral = [ZERO] * 4
        self.sync_integral = [ZERO] * 4


def law_step(
    p: LawParams,
    gains32: Sequence[Sequence[np.float32]],
    st: LawState,
    q: Sequence[np.float32],
    dq: Sequence[np.float32],
    q_d: Sequence[np.float32],
    dq_d: Sequence[np.float32],
    ddq_d: Sequence[np.float32],
    dt: np.float32,
) -> list[np.float32]:
    """d4_law_step in float32 (each operation rounded as the firmware's)."""
    e = [(q_d[i] - q[i]) * DEG for i in range(4)]
    de = [(dq_d[i] - dq[i]) * DEG for i in range(4)]
    coupled = p.law in (Law.SPID, Law.SSMC)
    x, xd, ff = [ZERO] * 4, [ZERO] * 4, [ZERO] * 4
    two = F32(2.0)
    for i in range(4):
        nx, pv = (i + 1) & 3, (i + 3) & 3
        if coupled:
            beta = gains32[3][i]
            d_e = two * e[i] - e[pv] - e[nx]
            d_de = two * de[i] - de[pv] - de[nx]
            st.sync_integral[i] = st.sync_integral[i] + d_e * dt
            x[i] = e[i] + beta * st.sync_integral[i]
            xd[i] = de[i] + beta * d_e
            ff[i] = beta * d_de
        else:
            x[i], xd[i], ff[i] = e[i], de[i], ZERO
    T = F32(p.time_unit)
    phi = F32(p.boundary_layer)
    u = [ZERO] * 4
    for i in range(4):
        if p.law in (Law.PID, Law.SPID):
            st.integral[i] = st.integral[i] + x[i] * dt
            u[i] = (
                gains32[0][i] * x[i] + gains32[1][i] * st.integral[i] + gains32[2][i] * (xd[i] * T)
            )
        elif p.law in (Law.SMC, Law.SSMC):
            lam, k, eta = gains32[0][i], gains32[1][i], gains32[2][i]
            s = lam * x[i] + xd[i] * T
            u_eq = lam * (xd[i] * T) + (ddq_d[i] * DEG + ff[i]) * (T * T) + k * s
            if phi > ZERO:
                r = s / phi
                w = ONE if r > ONE else (-ONE if r < -ONE else r)
            else:
                w = ONE if s > ZERO else (-ONE if s < ZERO else ZERO)
            u[i] = u_eq + eta * w
    return u
