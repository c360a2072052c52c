"""docs/protocol.md section 8c recomputed: the LAW bounds from the loop's stability at the
lightest joint inertia with one period of delay, and the MCUs' bounds equal to the document's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta4_env import description
from delta4_env.app.emulation.mcu_config import McuConfig
from delta4_env.backends.serial.law import LawBounds

J_LIGHT = 0.012  # kg*m^2: the lightest joint inertia (q = -20 deg)
T = 1e-3
DESC = description.load()
C = DESC.command_full_scale_torque / DESC.command_full_scale_volts * 180.0 / math.pi


def spectral_radius(kp: float, kd: float, j: float = J_LIGHT) -> float:
    """x = [q_k, dq_k, q_k-1, u_k-1]; u_k = -Kp q_k - Kd (q_k - q_k-1) / T, output at k+1."""
    a = np.array(
        [
            [1.0, T, 0.0, T * T / (2 * j) * C],
            [0.0, 1.0, 0.0, T / j * C],
            [1.0, 0.0, 0.0, 0.0],
            [-kp - kd / T, 0.0, kd / T, 0.0],
        ]
    )
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def stable_band(kp: float) -> tuple[float, float]:
    kds = np.linspace(1e-4, 1.5, 15001)
    ok = [kd for kd in kds if spectral_radius(kp, kd) < 1.0]
    return min(ok), max(ok)


@pytest.mark.parametrize(
    ("kp", "lo", "hi"), [(40.0, 0.064, 1.01), (100.0, 0.178, 0.904), (150.0, 0.309, 0.78)]
)
def test_the_documents_stable_bands(kp: float, lo: float, hi: float) -> None:
    band = stable_band(kp)
    assert band[0] == pytest.approx(lo, abs=2e-3) and band[1] == pytest.approx(hi, abs=2e-3)


def test_the_accepted_box_is_inside_the_stable_region() -> None:
    """Kp <= 100, 0.002 Kp <= Kd <= 0.9: every corner and a grid inside are stable; the v3
    example (kp 1e5) and the box's old corner (Kp 150, Kd 1.0) are not."""
    b = LawBounds()
    for kp in np.linspace(0.5, b.kp_max, 40):
        for kd in np.linspace(b.kd_per_kp * kp, b.kd_max, 25):
            assert spectral_radius(kp, kd) < 1.0, (kp, kd)
    assert spectral_radius(150.0, 1.0) > 1.0
    assert spectral_radius(1e5, 0.0) > 1.0


def test_mcu_bounds_are_the_documents() -> None:
    """The three MCUs take their bounds from McuConfig: the same as LawBounds and section 8c."""
    cfg = McuConfig.from_description(DESC, T, 5)
    b = LawBounds()
    assert (cfg.law_kp_max, cfg.law_kd_max) == (b.kp_max, b.kd_max) == (100.0, 0.9)
