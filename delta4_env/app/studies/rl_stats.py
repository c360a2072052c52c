"""Aggregate statistics over seeds as deep-RL results are reported (Agarwal et al. 2021, "Deep
reinforcement learning at the edge of the statistical precipice", NeurIPS; the ``rliable``
library's definitions, on numpy).

``scores`` are ``(runs, tasks)`` arrays: one row per seed, one column per trajectory. Lower is
better here (an RMSE), which only matters for :func:`probability_of_improvement`.

- :func:`iqm`: the interquartile mean, the mean of the middle 50 % of all run x task scores
  (``scipy.stats.trim_mean(x, 0.25)`` of the flattened scores, as rliable's ``aggregate_iqm``);
- :func:`stratified_bootstrap_ci`: percentile CI of a statistic over resamples that draw the
  runs *within each task* with replacement (the stratified bootstrap);
- :func:`probability_of_improvement`: P(X < Y) for a run X of one algorithm and a run Y of the
  other on the same task, averaged over tasks (the Mann-Whitney U statistic / (n m), ties 1/2).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Bootstrap resamples of a CI (rliable's default is 2000 for point estimates' CIs).
DEFAULT_REPS = 2000


def _two_d(scores: np.ndarray) -> np.ndarray:
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"scores must be (runs, tasks), got shape {np.shape(scores)}")
    if not np.all(np.isfinite(x)):
        raise ValueError("scores must be finite (a failed run has no RMSE: report it apart)")
    return x


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of every run x task score: ``scipy.stats.trim_mean(x, 0.25)`` of the
    flattened scores (rliable's ``aggregate_iqm``)."""
    x = np.sort(_two_d(scores).ravel())
    cut = int(0.25 * x.size)  # trim_mean's rule: floor(0.25 n) from each end
    kept = x[cut : x.size - cut]
    return float(np.mean(kept))


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic: Callable[[np.ndarray], float] = iqm,
    confidence: float = 0.95,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> tuple[float, float]:
    """The percentile CI of ``statistic`` over ``reps`` stratified bootstrap resamples (runs
    redrawn with replacement within each task column)."""
    x = _two_d(scores)
    runs, tasks = x.shape
    rng = np.random.default_rng(seed)
    values = np.empty(reps)
    cols = np.arange(tasks)
    for r in range(reps):
        idx = rng.integers(0, runs, size=(runs, tasks))
        values[r] = statistic(x[idx, cols])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def probability_of_improvement(lower: np.ndarray, other: np.ndarray) -> float:
    """P(a run of ``lower`` scores below a run of ``other`` on the same task), mean over tasks;
    ``other`` may have one run per task (a deterministic controller)."""
    x, y = _two_d(lower), _two_d(other)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"both need the same tasks, got {x.shape[1]} and {y.shape[1]}")
    per_task = []
    for t in range(x.shape[1]):
        a, b = x[:, t][:, None], y[:, t][None, :]
        per_task.append(np.mean((a < b) + 0.5 * (a == b)))
    return float(np.mean(per_task))


def poi_ci(
    lower: np.ndarray,
    other: np.ndarray,
    confidence: float = 0.95,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified bootstrap CI of :func:`probability_of_improvement` (both sides resampled)."""
    x, y = _two_d(lower), _two_d(other)
    rng = np.random.default_rng(seed)
    cols_x, cols_y = np.arange(x.shape[1]), np.arange(y.shape[1])
    values = np.empty(reps)
    for r in range(reps):
        ix = rng.integers(0, x.shape[0], size=x.shape)
        iy = rng.integers(0, y.shape[0], size=y.shape)
        values[r] = probability_of_improvement(x[ix, cols_x], y[iy, cols_y])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
