"""Summary statistics of a study: bootstrap over scenarios, paired win rates.

Every confidence interval is a 95 % percentile bootstrap over *scenarios* (resampling the
scenarios with replacement, B = 2000 by default, seeded), because the scenario is the unit of
the study: the same resample is applied to every controller of a paired comparison.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

DEFAULT_RESAMPLES = 2000


def _resample_indices(n: int, resamples: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(resamples, n))


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def summarize(
    values: Sequence[float], resamples: int = DEFAULT_RESAMPLES, seed: int = 0
) -> dict[str, Any]:
    """{"mean", "median", "p95", "ci95": [lo, hi], "ci95_mean": [lo, hi], "n"} of the finite
    values; ``ci95`` is the bootstrap CI of the median. None where there is no value."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": None, "median": None, "p95": None, "ci95": [None, None], "n": 0}
    idx = _resample_indices(x.size, resamples, seed)
    medians = np.median(x[idx], axis=1)
    means = np.mean(x[idx], axis=1)
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "ci95": [float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5))],
        "ci95_mean": [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))],
        "n": int(x.size),
    }


def wins(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per scenario: 1 where a < b, 0.5 on a tie, 0 where a > b. NaN (a failed episode) loses to
    any number; two NaNs tie."""
    a = np.where(np.isfinite(a), a, np.inf)
    b = np.where(np.isfinite(b), b, np.inf)
    return np.where(a < b, 1.0, np.where(a == b, 0.5, 0.0))


def win_rate(
    a: Sequence[float], b: Sequence[float], resamples: int = DEFAULT_RESAMPLES, seed: int = 0
) -> tuple[float | None, list[float | None]]:
    """Fraction of scenarios where ``a`` is lower than ``b`` (paired), with its bootstrap CI."""
    w = wins(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    if w.size == 0:
        return None, [None, None]
    idx = _resample_indices(w.size, resamples, seed)
    rates = np.mean(w[idx], axis=1)
    return float(np.mean(w)), [float(np.percentile(rates, 2.5)), float(np.percentile(rates, 97.5))]


def paired(
    a_tracking: Sequence[float],
    b_tracking: Sequence[float],
    a_sync: Sequence[float],
    b_sync: Sequence[float],
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> dict[str, Any]:
    """{"tracking_win_rate", "sync_win_rate", "ci95_sync_win_rate", "ci95_tracking_win_rate",
    "n", "median_sync_ratio"}: how often controller a beats b on the same scenario."""
    tr, tr_ci = win_rate(a_tracking, b_tracking, resamples, seed)
    sy, sy_ci = win_rate(a_sync, b_sync, resamples, seed)
    ratio = np.asarray(a_sync, dtype=float) / np.asarray(b_sync, dtype=float)
    ratio = ratio[np.isfinite(ratio)]
    return {
        "tracking_win_rate": tr,
        "sync_win_rate": sy,
        "ci95_sync_win_rate": sy_ci,
        "ci95_tracking_win_rate": tr_ci,
        "median_sync_ratio": _finite(float(np.median(ratio))) if ratio.size else None,
        "n": len(a_sync),
    }
