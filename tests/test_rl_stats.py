"""The seed statistics (Agarwal et al. 2021) against their definitions."""

from __future__ import annotations

import numpy as np
import pytest

from delta4_env.app.studies import rl_stats, seed_report


def test_iqm_is_the_25_percent_trimmed_mean_of_all_runs_and_tasks():
    x = np.random.default_rng(0).lognormal(size=(10, 4))
    middle = np.sort(x.ravel())[10:30]  # 40 scores: 10 cut from each end
    assert rl_stats.iqm(x) == pytest.approx(middle.mean(), rel=1e-12)


def test_stratified_ci_brackets_the_iqm_and_resamples_within_tasks():
    rng = np.random.default_rng(1)
    x = np.stack([rng.normal(1.0, 0.1, 10), rng.normal(100.0, 0.1, 10)], axis=1)
    lo, hi = rl_stats.stratified_bootstrap_ci(x, reps=500)
    assert lo <= rl_stats.iqm(x) <= hi
    # every resample keeps one half of its scores near 1 and half near 100: the IQM stays in
    # the gap between the tasks' values only if the resampling is stratified
    assert lo > 1.0 and hi < 100.0


def test_probability_of_improvement():
    lower = np.array([[1.0], [2.0], [3.0]])
    assert rl_stats.probability_of_improvement(lower, np.array([[2.0]])) == pytest.approx(0.5)
    assert rl_stats.probability_of_improvement(lower, np.array([[10.0]])) == 1.0
    lo, hi = rl_stats.poi_ci(lower, np.array([[10.0]]), reps=200)
    assert lo == hi == 1.0
    with pytest.raises(ValueError, match="finite"):
        rl_stats.iqm(np.array([1.0, np.nan]))


def test_report_goals_and_time_to_goal():
    scores = {
        "base": {"circle": {"tracking_rmse_deg": 0.1, "sync_rmse_deg": 0.03}},
        "models": {
            str(s): {"circle": {"tracking_rmse_deg": 0.02 + 0.001 * s, "sync_rmse_deg": 0.028}}
            for s in range(10)
        },
    }
    doc = seed_report.aggregate(scores, reps=300)
    tr = doc["trajectories"]["circle"]["tracking_rmse_deg"]
    assert tr["goal_met"] and tr["probability_of_improvement"] == 1.0
    sy = doc["trajectories"]["circle"]["sync_rmse_deg"]
    assert not sy["goal_met"]  # 0.028 > 0.9 x 0.03
    curve = [
        {"tracking_rmse_deg": 0.1, "wall_s": 1.0},
        {"tracking_rmse_deg": 0.05, "wall_s": 9.0},
        {"tracking_rmse_deg": 0.03, "wall_s": 17.5},
    ]
    assert seed_report.time_to_goal(curve) == 17.5
    assert seed_report.time_to_goal(curve[:2]) is None
