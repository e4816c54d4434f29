"""Aggregates over tasks and runs (rliable's IQM with stratified bootstrap, probability of improvement, profiles)."""

from __future__ import annotations

import numpy as np
import pytest

from ldectl.evaluation.aggregate import aggregate_iqm, improvement_probability, performance_profile


def test_iqm_pools_every_run_of_every_task():
    result = aggregate_iqm({"s1": [1.0, 2.0, 3.0, 4.0], "s2": [5.0, 6.0, 7.0, 8.0, np.nan]})
    assert result["iqm"] == pytest.approx(4.5)  # the middle four of 1..8
    assert result["mean"] == pytest.approx(4.5)
    assert (result["n_runs"], result["n_tasks"]) == (8, 2)
    lo, hi = result["ci95"]
    assert 1.0 <= lo < 4.5 < hi <= 8.0


def test_bootstrap_is_stratified_by_task():
    """Each task keeps its runs: resampling within s1 = [0, 0] and s2 = [1, 1] always gives 0, 0, 1, 1."""
    result = aggregate_iqm({"s1": [0.0, 0.0], "s2": [1.0, 1.0]})
    assert result["iqm"] == 0.5 and result["ci95"] == [0.5, 0.5]


def test_empty_and_constant_inputs():
    assert aggregate_iqm({"s1": [np.nan]}) == {"iqm": None, "mean": None, "ci95": None, "n_runs": 0, "n_tasks": 0}
    assert aggregate_iqm({"s1": [0.25, 0.25, 0.25]})["ci95"] == [0.25, 0.25]


def test_probability_of_improvement_averages_over_shared_tasks():
    x = {"s1": [2.0, 3.0], "s2": [0.0], "only-x": [9.0]}
    y = {"s1": [1.0, 1.0], "s2": [1.0]}
    higher = improvement_probability(x, y, higher_is_better=True)
    assert higher["probability"] == pytest.approx(0.5)  # s1: always better, s2: always worse
    assert higher["n_tasks"] == 2
    lower = improvement_probability(x, y, higher_is_better=False)
    assert lower["probability"] == pytest.approx(0.5)
    ties = improvement_probability({"s1": [1.0, 3.0]}, {"s1": [1.0]})
    assert ties["probability"] == pytest.approx(0.75)  # one tie (half), one win
    assert improvement_probability({"s1": [1.0]}, {"s2": [1.0]})["probability"] is None


def test_performance_profile_counts_runs_past_each_threshold():
    tasks = {"s1": [0.2, 0.6], "s2": [1.0]}
    up = performance_profile(tasks, [0.0, 0.5, 1.0], higher_is_better=True)
    assert up["fraction"] == pytest.approx([1.0, 2 / 3, 1 / 3])
    down = performance_profile(tasks, [0.0, 0.5, 1.0], higher_is_better=False)
    assert down["fraction"] == pytest.approx([0.0, 1 / 3, 1.0])
    assert all(lo <= f <= hi for lo, f, hi in zip(up["lo"], up["fraction"], up["hi"], strict=True))
    assert up["n_runs"] == 3
