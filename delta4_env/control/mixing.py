"""The residual mixing, written once: applied = clip(base + alpha * residual, -1, 1).

Used by the training wrapper (:class:`agents.residual_wrapper.ResidualWrapper`), the deployed
predictor (:class:`agents.residual_policy.ResidualPolicy`) and anything that runs the residual
on a rig, so that the three apply exactly the same action (bit for bit).
"""

from __future__ import annotations

import numpy as np


def residual_offset(alpha: float, residual: np.ndarray) -> np.ndarray:
    """alpha * residual (float64), the torque offset in normalized units, held K steps."""
    return alpha * np.asarray(residual, dtype=np.float64)


def _clipped_sum(base_action: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """clip(base + offset, -1, 1) as float64, and where the clip changed a value."""
    raw = np.asarray(base_action, dtype=np.float64) + offset
    applied = np.clip(raw, -1.0, 1.0)
    return applied, applied != raw


def mix(base_action: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, bool]:
    """(clip(base + offset, -1, 1) as float64, whether the clip changed anything, for one
    robot or a whole batch)."""
    applied, changed = _clipped_sum(base_action, offset)
    return applied, bool(changed.any())


def mix_batch(base_action: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`mix` for N robots at once (N, 4): (applied float64, clipped (N,) bool)."""
    applied, changed = _clipped_sum(base_action, offset)
    return applied, changed.any(axis=-1)
