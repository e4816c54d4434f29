"""Aggregate statistics for per-episode and per-seed metrics (docs/metrics.md).

This module owns how evaluation numbers are summarised: mean, sample std and a
95 % percentile-bootstrap confidence interval per metric; paired comparisons of
two entries evaluated over the same episodes; interquartile means (IQM) over
training seeds; and the table of which metric keys are "higher is better".

Conventions shared by every function:

- Inputs are 1-D array-likes of shape ``(n,)``. Non-finite values (NaN, ±inf)
  mean "undefined in this episode" (e.g. flight time of an episode that never
  succeeded) and are dropped before anything is computed; ``n`` counts the
  finite values that remain.
- Randomness comes only from ``np.random.default_rng(seed)``, so the same call
  with the same seed prints identical numbers.
- Primitives (``bootstrap_ci``, ``interquartile_mean``,
  ``probability_of_improvement``) raise ``ValueError`` on an empty sample;
  summaries (``summarize``, ``paired_difference``, ``seed_group_summary``)
  return ``None`` for undefined fields instead, so a report can still print them.
- Summaries return plain Python floats and lists, ready for ``json.dumps``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import trim_mean

N_BOOT = 2000
"""Default number of bootstrap resamples."""

CONFIDENCE = 0.95
"""Confidence level of the ``ci95`` intervals."""

IQM_TRIM = 0.25
"""Fraction cut from each tail for the interquartile mean."""

# Cap on the size of one block of resampled values (n_boot rows × n columns);
# larger problems are resampled in row blocks so memory stays bounded.
_MAX_RESAMPLE_ELEMENTS = 1 << 22

HIGHER_IS_BETTER: dict[str, bool] = {
    "collision_rate": False,
    "drone_collision_rate": False,
    "obstacle_collision_rate": False,
    "episode_collision_rate": False,
    "completion_rate": True,
    "mission_success_rate": True,
    "timeout_rate": False,
    "flight_time_s": False,
    "arrival_time_s": False,
    "energy_kj": False,
    "swarm_energy_kj": False,
    "response_time_s": False,
    "unanswered_encounters": False,
    "formation_error_m": False,
    "min_separation_m": True,
    "min_clearance_m": True,
    "path_length_m": False,
    "boundary_violation_rate": False,
    "episode_reward": True,
}
"""For each docs/metrics.md metric key (plus ``episode_reward``): True if larger is better."""

Statistic = Callable[..., Any]
"""A reduction called as ``stat(x, axis=-1)``: ``(..., n) -> (...)``, e.g. ``np.mean``."""


# ----------------------------------------------------------------------------
# input handling and the bootstrap core


def _as_sample(values: ArrayLike, name: str = "values") -> np.ndarray:
    """Return ``values`` as a float array of shape ``(n,)`` (not yet filtered)."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got an array of shape {array.shape}")
    return array


def _finite(values: ArrayLike, name: str = "values") -> np.ndarray:
    """Return the finite entries of ``values``, shape ``(n_finite,)``."""
    array = _as_sample(values, name)
    return array[np.isfinite(array)]


def _check_bootstrap_args(confidence: float, n_boot: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence {confidence} must lie strictly between 0 and 1")
    if n_boot < 1:
        raise ValueError(f"n_boot {n_boot} must be at least 1")


def _bootstrap_distribution(
    sample: np.ndarray, stat: Statistic, n_boot: int, rng: np.random.Generator
) -> np.ndarray:
    """Statistic of ``n_boot`` resamples with replacement: ``(n,) -> (n_boot,)``.

    Each block draws an index matrix ``(rows, n)`` and applies ``stat`` along the
    last axis, so there is no Python loop over resamples unless a problem is too
    large for one block.
    """
    n = sample.shape[0]
    rows_per_block = max(1, _MAX_RESAMPLE_ELEMENTS // n)
    blocks = []
    for start in range(0, n_boot, rows_per_block):
        rows = min(rows_per_block, n_boot - start)
        indices = rng.integers(0, n, size=(rows, n))
        blocks.append(np.asarray(stat(sample[indices], axis=-1), dtype=float))
    return np.concatenate(blocks)


def _percentile_interval(
    distribution: np.ndarray, confidence: float
) -> tuple[float, float]:
    """Equal-tailed percentile interval of a bootstrap distribution ``(n_boot,)``.

    The upper bound is taken as the negated lower quantile of the negated
    distribution. Mathematically that is the usual upper quantile; numerically it
    makes the interval exactly antisymmetric, so negating the data (swapping
    entry and baseline) negates the interval bit for bit.
    """
    tail = (1.0 - confidence) / 2.0
    lo = float(np.quantile(distribution, tail))
    hi = float(-np.quantile(-distribution, tail))
    return lo, hi


def _bootstrap_ci_of_sample(
    sample: np.ndarray, stat: Statistic, confidence: float, n_boot: int, seed: int
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``stat`` for an already filtered, non-empty sample."""
    if np.all(sample == sample[0]):
        # every resample is the sample itself: the interval is the point, exactly
        # (resampled means could otherwise differ from it in the last bit)
        point = float(stat(sample))
        return point, point
    rng = np.random.default_rng(seed)
    distribution = _bootstrap_distribution(sample, stat, n_boot, rng)
    return _percentile_interval(distribution, confidence)


def _interquartile_mean_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """IQM along ``axis``: ``(..., n) -> (...)``; usable as a bootstrap ``stat``."""
    return trim_mean(values, IQM_TRIM, axis=axis)


def _score_pairs(difference: np.ndarray, higher_is_better: bool) -> float:
    """Mean of 1 (improvement), 0.5 (tie), 0 (worse) over differences entry − other."""
    improved = difference > 0 if higher_is_better else difference < 0
    tied = difference == 0
    return float(
        (2 * np.count_nonzero(improved) + np.count_nonzero(tied))
        / (2 * difference.size)
    )


# ----------------------------------------------------------------------------
# per-episode summaries


def bootstrap_ci(
    values: ArrayLike,
    stat: Statistic = np.mean,
    confidence: float = CONFIDENCE,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of ``stat`` over ``values``.

    Args:
        values: sample, shape ``(n,)``; non-finite entries are dropped.
        stat: reduction called as ``stat(x, axis=-1)`` on resamples of shape
            ``(n_boot, n)`` and as ``stat(x)`` on the sample, e.g. ``np.mean``,
            ``np.median``.
        confidence: two-sided level, e.g. 0.95 for the 2.5 % and 97.5 % quantiles.
        n_boot: number of resamples.
        seed: seed of ``np.random.default_rng``.

    Returns:
        ``(lo, hi)``. A constant sample (including a single value) gives
        ``(stat(x), stat(x))`` exactly.

    Raises:
        ValueError: no finite values, ``values`` not 1-D, or bad ``confidence`` /
            ``n_boot``.
    """
    _check_bootstrap_args(confidence, n_boot)
    sample = _finite(values)
    if sample.size == 0:
        raise ValueError("bootstrap_ci needs at least one finite value, got none")
    return _bootstrap_ci_of_sample(sample, stat, confidence, n_boot, seed)


def summarize(values: ArrayLike, n_boot: int = N_BOOT, seed: int = 0) -> dict[str, Any]:
    """Mean, sample std and 95 % bootstrap CI of the mean of one metric.

    Args:
        values: per-episode metric, shape ``(n,)``; non-finite entries (episodes
            where the metric is undefined) are dropped.
        n_boot: number of bootstrap resamples.
        seed: seed of ``np.random.default_rng``.

    Returns:
        ``{"mean": float, "std": float, "ci95": [lo, hi], "n": int}`` where
        ``std`` uses ``ddof=1`` (0.0 for fewer than two values) and ``n`` counts
        the finite values. With no finite values, mean, std and ci95 are ``None``
        and ``n`` is 0.
    """
    _check_bootstrap_args(CONFIDENCE, n_boot)
    sample = _finite(values)
    n = int(sample.size)
    if n == 0:
        return {"mean": None, "std": None, "ci95": None, "n": 0}
    lo, hi = _bootstrap_ci_of_sample(sample, np.mean, CONFIDENCE, n_boot, seed)
    return {
        "mean": float(np.mean(sample)),
        "std": float(np.std(sample, ddof=1)) if n >= 2 else 0.0,
        "ci95": [lo, hi],
        "n": n,
    }


def paired_difference(
    entry: ArrayLike,
    baseline: ArrayLike,
    higher_is_better: bool = True,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> dict[str, Any]:
    """Compare two entries evaluated over the same episodes (same seeds, same order).

    Episode ``k`` of ``entry`` and of ``baseline`` must be the same episode; a pair
    is dropped when either value is non-finite. The CI is a paired bootstrap:
    episode indices are resampled and the same indices are used for both entries
    (equivalently, the differences are resampled).

    ``prob_improvement`` is the probability that, on a randomly chosen one of the
    paired episodes, the entry does better than the baseline, counting ties as
    half::

        P(entry_k > baseline_k) + 0.5 * P(entry_k == baseline_k)   # higher_is_better
        P(entry_k < baseline_k) + 0.5 * P(entry_k == baseline_k)   # otherwise

    Args:
        entry: metric of the entry per episode, shape ``(n,)``.
        baseline: metric of the baseline over the same episodes, shape ``(n,)``.
        higher_is_better: direction of the metric (see ``HIGHER_IS_BETTER``); it
            only affects ``prob_improvement``.
        n_boot: number of bootstrap resamples.
        seed: seed of ``np.random.default_rng``.

    Returns:
        ``{"mean_diff": float, "ci95": [lo, hi], "prob_improvement": float,
        "n": int}`` with ``mean_diff`` the mean of ``entry − baseline`` (not
        direction-adjusted) and ``n`` the number of finite pairs. With no finite
        pairs the float fields are ``None`` and ``n`` is 0. Swapping entry and
        baseline negates ``mean_diff`` and the CI and gives ``1 − prob``.

    Raises:
        ValueError: the two arrays differ in length or are not 1-D.
    """
    _check_bootstrap_args(CONFIDENCE, n_boot)
    entry_values = _as_sample(entry, "entry")
    baseline_values = _as_sample(baseline, "baseline")
    if entry_values.shape != baseline_values.shape:
        raise ValueError(
            f"paired comparison needs the same episodes: entry has {entry_values.size} "
            f"values, baseline has {baseline_values.size}"
        )
    both_finite = np.isfinite(entry_values) & np.isfinite(baseline_values)
    difference = entry_values[both_finite] - baseline_values[both_finite]
    n = int(difference.size)
    if n == 0:
        return {"mean_diff": None, "ci95": None, "prob_improvement": None, "n": 0}
    lo, hi = _bootstrap_ci_of_sample(difference, np.mean, CONFIDENCE, n_boot, seed)
    return {
        "mean_diff": float(np.mean(difference)),
        "ci95": [lo, hi],
        "prob_improvement": _score_pairs(difference, higher_is_better),
        "n": n,
    }


# ----------------------------------------------------------------------------
# per-seed (grouped-run) summaries


def interquartile_mean(values: ArrayLike) -> float:
    """Mean of the middle 50 % of ``values`` (shape ``(n,)``), non-finite dropped.

    ``floor(0.25 n)`` values are cut from each end (``scipy.stats.trim_mean``), so
    fewer than four values give the plain mean.

    Raises:
        ValueError: no finite values.
    """
    sample = _finite(values)
    if sample.size == 0:
        raise ValueError("interquartile_mean needs at least one finite value, got none")
    return float(_interquartile_mean_along(sample))


def seed_group_summary(
    per_seed_values: ArrayLike, n_boot: int = N_BOOT, seed: int = 0
) -> dict[str, Any]:
    """IQM, mean and bootstrap CI (over seeds) of the IQM for one entry's seeds.

    Args:
        per_seed_values: one aggregated metric per training seed, shape
            ``(n_seeds,)``; non-finite entries are dropped.
        n_boot: number of bootstrap resamples of the seeds.
        seed: seed of ``np.random.default_rng`` (the resampling, not a training seed).

    Returns:
        ``{"iqm": float, "mean": float, "ci95": [lo, hi], "n_seeds": int}``.
        With a single seed the CI is the point; with none, the float fields are
        ``None`` and ``n_seeds`` is 0.
    """
    _check_bootstrap_args(CONFIDENCE, n_boot)
    sample = _finite(per_seed_values, "per_seed_values")
    n_seeds = int(sample.size)
    if n_seeds == 0:
        return {"iqm": None, "mean": None, "ci95": None, "n_seeds": 0}
    lo, hi = _bootstrap_ci_of_sample(
        sample, _interquartile_mean_along, CONFIDENCE, n_boot, seed
    )
    return {
        "iqm": float(_interquartile_mean_along(sample)),
        "mean": float(np.mean(sample)),
        "ci95": [lo, hi],
        "n_seeds": n_seeds,
    }


def probability_of_improvement(
    x_seeds: ArrayLike, y_seeds: ArrayLike, higher_is_better: bool = True
) -> float:
    """Mann-Whitney probability that X improves on Y, over all pairs of seeds.

    ``P(X > Y) + 0.5 * P(X == Y)`` (``<`` when lower is better), where X and Y are
    drawn uniformly and independently from ``x_seeds`` (shape ``(n_x,)``) and
    ``y_seeds`` (shape ``(n_y,)``), i.e. the mean score over all ``n_x * n_y``
    pairs. Unlike ``paired_difference`` the groups need not be paired or of equal
    size. Non-finite entries are dropped.

    Raises:
        ValueError: either group has no finite values.
    """
    x = _finite(x_seeds, "x_seeds")
    y = _finite(y_seeds, "y_seeds")
    if x.size == 0 or y.size == 0:
        raise ValueError(
            "probability_of_improvement needs finite values in both groups, got "
            f"{x.size} and {y.size}"
        )
    return _score_pairs(x[:, None] - y[None, :], higher_is_better)
