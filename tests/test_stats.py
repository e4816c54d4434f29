"""Tests for ldectl.evaluation.stats: bootstrap CIs, paired comparisons, IQM."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldectl.evaluation import stats
from ldectl.evaluation.stats import (
    HIGHER_IS_BETTER,
    N_BOOT,
    bootstrap_ci,
    interquartile_mean,
    paired_difference,
    probability_of_improvement,
    seed_group_summary,
    summarize,
)


def normal_sample(n: int = 400, mean: float = 3.0, sigma: float = 2.0, seed: int = 0):
    return np.random.default_rng(seed).normal(mean, sigma, size=n)


# ----------------------------------------------------------------------------
# summarize / bootstrap_ci


@pytest.mark.parametrize("value", [0.1, -3.7, 1e6, 0.0])
@pytest.mark.parametrize("n", [1, 2, 17])
def test_constant_sample_ci_is_the_point(value, n):
    summary = summarize([value] * n)
    assert summary["ci95"] == [summary["mean"], summary["mean"]]
    assert summary["std"] == 0.0
    assert summary["n"] == n


def test_normal_sample_ci_contains_true_mean_with_expected_width():
    n, true_mean, sigma = 400, 3.0, 2.0
    lo, hi = bootstrap_ci(normal_sample(n, true_mean, sigma))
    assert lo < true_mean < hi
    expected_width = 2 * 1.96 * sigma / math.sqrt(n)
    assert (hi - lo) == pytest.approx(expected_width, rel=0.2)


def test_ci_coverage_over_many_normal_samples():
    # one sample can miss the true mean by chance (5 %); over many samples the
    # interval should cover it about 95 % of the time
    true_mean = 3.0
    covered = [
        lo < true_mean < hi
        for lo, hi in (
            bootstrap_ci(normal_sample(100, true_mean, 2.0, seed=1000 + k), seed=k)
            for k in range(200)
        )
    ]
    assert 0.88 <= np.mean(covered) <= 0.99


def test_summarize_values_and_json():
    values = normal_sample(50)
    summary = summarize(values)
    assert summary["mean"] == pytest.approx(np.mean(values))
    assert summary["std"] == pytest.approx(np.std(values, ddof=1))
    assert summary["n"] == 50
    lo, hi = summary["ci95"]
    assert lo < summary["mean"] < hi
    assert all(type(v) is float for v in (summary["mean"], summary["std"], lo, hi))
    json.dumps(summary)


def test_same_seed_identical_different_seed_differs():
    values = normal_sample(100)
    assert summarize(values, seed=3) == summarize(values, seed=3)
    assert bootstrap_ci(values, seed=3) == bootstrap_ci(values, seed=3)
    assert bootstrap_ci(values, seed=3) != bootstrap_ci(values, seed=4)


def test_default_n_boot_is_the_module_constant():
    values = normal_sample(30)
    assert bootstrap_ci(values) == bootstrap_ci(values, n_boot=N_BOOT, seed=0)


def test_blocked_resampling_matches_single_block(monkeypatch):
    values = normal_sample(64)
    whole = bootstrap_ci(values, n_boot=500)
    monkeypatch.setattr(stats, "_MAX_RESAMPLE_ELEMENTS", 64 * 37)
    # same draws in the same order, so the same interval
    assert bootstrap_ci(values, n_boot=500) == pytest.approx(whole)


def test_bootstrap_ci_with_other_statistic():
    values = normal_sample(200)
    lo, hi = bootstrap_ci(values, stat=np.median)
    assert lo < np.median(values) < hi


def test_nan_values_are_dropped():
    values = normal_sample(40)
    with_nan = np.concatenate([values[:10], [np.nan, np.nan], values[10:], [np.nan]])
    assert summarize(with_nan) == summarize(values)
    assert summarize(with_nan)["n"] == 40


def test_all_nan_gives_none_and_zero():
    assert summarize([np.nan, np.nan]) == {
        "mean": None,
        "std": None,
        "ci95": None,
        "n": 0,
    }
    assert summarize([]) == {"mean": None, "std": None, "ci95": None, "n": 0}
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci([np.nan])


def test_single_value_has_zero_std():
    assert summarize([np.nan, 4.5]) == {
        "mean": 4.5,
        "std": 0.0,
        "ci95": [4.5, 4.5],
        "n": 1,
    }


@pytest.mark.parametrize("confidence", [0.0, 1.0, 1.5])
def test_bad_confidence_is_rejected(confidence):
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1.0, 2.0], confidence=confidence)


def test_non_1d_input_is_rejected():
    with pytest.raises(ValueError, match="1-D"):
        summarize([[1.0, 2.0], [3.0, 4.0]])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False),
        min_size=1,
        max_size=40,
    ),
    st.integers(min_value=0, max_value=2**32 - 1),
)
def test_summarize_ci_contains_sample_mean(values, seed):
    summary = summarize(values, n_boot=500, seed=seed)
    # the resampled means are computed in a different order than the sample
    # mean, so allow for rounding in the last bits
    tolerance = 1e-9 * max(1.0, max(abs(v) for v in values))
    lo, hi = summary["ci95"]
    assert lo - tolerance <= summary["mean"] <= hi + tolerance
    assert lo <= hi
    assert summary["n"] == len(values)


# ----------------------------------------------------------------------------
# paired_difference


def test_entry_against_itself():
    values = normal_sample(80)
    result = paired_difference(values, values)
    assert result == {
        "mean_diff": 0.0,
        "ci95": [0.0, 0.0],
        "prob_improvement": 0.5,
        "n": 80,
    }


@pytest.mark.parametrize("higher_is_better", [True, False])
def test_swapping_flips_sign_and_probability(higher_is_better):
    entry = normal_sample(120, mean=3.2, seed=1)
    baseline = normal_sample(120, mean=3.0, seed=2)
    forward = paired_difference(entry, baseline, higher_is_better=higher_is_better)
    backward = paired_difference(baseline, entry, higher_is_better=higher_is_better)
    assert backward["mean_diff"] == pytest.approx(-forward["mean_diff"])
    assert backward["ci95"] == [-forward["ci95"][1], -forward["ci95"][0]]
    assert backward["prob_improvement"] == pytest.approx(
        1 - forward["prob_improvement"]
    )
    assert forward["ci95"][0] < forward["mean_diff"] < forward["ci95"][1]


def test_shifted_sample_has_exact_difference():
    # dyadic baseline values, so baseline + 1 and the differences are exact in floats
    baseline = np.round(normal_sample(60) * 1024) / 1024
    result = paired_difference(baseline + 1.0, baseline)
    assert result["mean_diff"] == 1.0
    assert result["ci95"] == [1.0, 1.0]
    assert result["prob_improvement"] == 1.0
    lower_better = paired_difference(baseline + 1.0, baseline, higher_is_better=False)
    assert lower_better["prob_improvement"] == 0.0
    assert lower_better["mean_diff"] == 1.0


def test_paired_probability_counts_ties_as_half():
    entry = [3.0, 1.0, 2.0, 5.0]
    baseline = [1.0, 1.0, 4.0, 0.0]
    # wins, tie, loss, win -> (2 + 0.5) / 4
    assert paired_difference(entry, baseline)["prob_improvement"] == 0.625
    assert (
        paired_difference(entry, baseline, higher_is_better=False)["prob_improvement"]
        == 0.375
    )


def test_paired_drops_pairs_with_nan_on_either_side():
    entry = np.array([1.0, np.nan, 3.0, 4.0, 7.0])
    baseline = np.array([0.0, 2.0, np.nan, 2.0, 5.0])
    result = paired_difference(entry, baseline)
    assert result["n"] == 3
    assert result["mean_diff"] == pytest.approx((1.0 + 2.0 + 2.0) / 3)
    assert paired_difference([np.nan], [1.0]) == {
        "mean_diff": None,
        "ci95": None,
        "prob_improvement": None,
        "n": 0,
    }


def test_paired_rejects_different_lengths():
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference([1.0, 2.0, 3.0], [1.0, 2.0])


def test_paired_is_seeded():
    entry, baseline = normal_sample(50, seed=1), normal_sample(50, seed=2)
    assert paired_difference(entry, baseline, seed=5) == paired_difference(
        entry, baseline, seed=5
    )
    assert (
        paired_difference(entry, baseline, seed=5)["ci95"]
        != paired_difference(entry, baseline, seed=6)["ci95"]
    )


# ----------------------------------------------------------------------------
# seeds: IQM and probability of improvement


def test_interquartile_mean_is_robust_to_outlier():
    values = [1, 2, 3, 4, 100, 5, 6, 7]
    # sorted: 1 2 | 3 4 5 6 | 7 100 -> mean of the middle four
    assert interquartile_mean(values) == 4.5
    assert interquartile_mean(values) < np.mean(values)
    assert interquartile_mean([1.0, 2.0, np.nan, 6.0]) == 3.0  # n=3: nothing cut
    with pytest.raises(ValueError, match="finite"):
        interquartile_mean([np.nan])


def test_seed_group_summary():
    per_seed = [0.8, 0.82, 0.79, 0.85, 0.1, 0.81, 0.83, 0.84]
    summary = seed_group_summary(per_seed)
    assert summary["iqm"] == pytest.approx(interquartile_mean(per_seed))
    assert summary["mean"] == pytest.approx(np.mean(per_seed))
    assert summary["n_seeds"] == 8
    lo, hi = summary["ci95"]
    assert lo <= summary["iqm"] <= hi
    assert summary == seed_group_summary(per_seed)
    json.dumps(summary)


def test_seed_group_summary_small_groups():
    assert seed_group_summary([0.7]) == {
        "iqm": 0.7,
        "mean": 0.7,
        "ci95": [0.7, 0.7],
        "n_seeds": 1,
    }
    assert seed_group_summary([np.nan]) == {
        "iqm": None,
        "mean": None,
        "ci95": None,
        "n_seeds": 0,
    }


def test_probability_of_improvement_hand_computed():
    x = [1.0, 2.0, 3.0]
    y = [2.0, 2.0]
    # pairs (x, y): 1<2, 1<2, 2=2, 2=2, 3>2, 3>2 -> (2 + 0.5 * 2) / 6
    assert probability_of_improvement(x, y, higher_is_better=True) == pytest.approx(0.5)
    x = [3.0, 4.0]
    y = [1.0, 3.0, 5.0]
    # 3: >1, =3, <5 -> 1.5;  4: >1, >3, <5 -> 2;  total 3.5 / 6
    assert probability_of_improvement(x, y, higher_is_better=True) == pytest.approx(
        3.5 / 6
    )
    assert probability_of_improvement(x, y, higher_is_better=False) == pytest.approx(
        2.5 / 6
    )
    assert probability_of_improvement(y, x, higher_is_better=True) == pytest.approx(
        2.5 / 6
    )
    assert probability_of_improvement([1.0, 2.0], [1.0, 2.0]) == 0.5
    with pytest.raises(ValueError, match="both groups"):
        probability_of_improvement([np.nan], [1.0])


# ----------------------------------------------------------------------------
# metric directions


def test_higher_is_better_directions():
    assert HIGHER_IS_BETTER["completion_rate"] is True
    assert HIGHER_IS_BETTER["min_clearance_m"] is True
    assert HIGHER_IS_BETTER["collision_rate"] is False
    assert HIGHER_IS_BETTER["energy_kj"] is False
    assert all(isinstance(v, bool) for v in HIGHER_IS_BETTER.values())
    assert len(HIGHER_IS_BETTER) == 19
