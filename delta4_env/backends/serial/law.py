"""The LAW frame's content (docs/protocol.md section 16): a law, its per-sample time unit, its
boundary layer and its gains, with the validation every MCU applies (``d4_law_check``), and the
LAW of a paper controller. The laws themselves run on the MCU (``firmware/core/d4_law.c``; the
reference MCU: :mod:`delta4_env.app.emulation.mcu_law`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from delta4_env.backends.serial.protocol import Law

F32 = np.float32


@dataclasses.dataclass(frozen=True)
class LawParams:
    """A LAW frame's content: ``gains[p][j]`` for parameter p (PID kp ki kd beta; SMC lam k
    eta beta) and joint j."""

    law: Law
    time_unit: float  # s: the period for derivatives per sample, or 1.0
    boundary_layer: float  # phi; 0 for sign(s)
    gains: tuple[tuple[float, float, float, float], ...]

    def flat(self) -> list[float]:
        return [float(g) for row in self.gains for g in row]

    def check(self, full_scale_volts: float) -> bool:
        """The firmware's d4_law_check: True when usable."""

        def within(x: float, lo: float, hi: float) -> bool:
            return math.isfinite(x) and lo <= x <= hi

        x32 = [float(F32(x)) for x in self.flat()]
        if int(self.law) > Law.SSMC or not within(float(F32(self.time_unit)), 1e-6, 1.0):
            return False
        if not within(float(F32(self.boundary_layer)), 0.0, 1e6):
            return False
        for j in range(4):
            if any(not within(x32[4 * p + j], 0.0, 1e5) for p in range(3)):
                return False
            if not within(x32[12 + j], 0.0, 1e3):
                return False
            if self.law >= Law.SMC and x32[8 + j] > float(F32(full_scale_volts)):
                return False
        return True


def law_params_from_controller(controller: object) -> LawParams:
    """The LAW of a ``baselines`` controller (PID, SPID, SMC, SSMC) with its gains and units."""
    name = getattr(controller, "name", None)
    law = {"pid": Law.PID, "spid": Law.SPID, "smc": Law.SMC, "ssmc": Law.SSMC}.get(str(name))
    if law is None:
        raise ValueError(
            f"--on-mcu runs pid, spid, smc or ssmc on the MCU, not {name!r} (a residual agent "
            "runs its base law there)"
        )
    g = controller.gains  # type: ignore[attr-defined]
    if law in (Law.PID, Law.SPID):
        rows = [g.array("kp"), g.array("ki"), g.array("kd")]
    else:
        rows = [g.array("lam"), g.array("k"), g.array("eta")]
    beta = g.array("beta") if law in (Law.SPID, Law.SSMC) else np.zeros(4)
    rows.append(beta)
    phi = getattr(controller, "boundary_layer", None) or 0.0
    return LawParams(
        law,
        float(controller.time_unit),  # type: ignore[attr-defined]
        float(phi),
        tuple(tuple(float(x) for x in row) for row in rows),
    )
