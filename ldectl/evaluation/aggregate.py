"""Aggregates over runs and tasks, after rliable (Agarwal et al., "Deep RL at the edge of the statistical precipice", 2021).

A learner's results form a set of *tasks* (a scenario, or a swarm size),
each with one score per *run* (a training seed); tasks may have different
run counts and a missing run is simply absent. Over such a set:

- :func:`aggregate_iqm`: the interquartile mean of all scores, with a 95 %
  *stratified* bootstrap CI: each bootstrap sample resamples the runs of
  every task separately (with replacement), so each task keeps its weight;
- :func:`improvement_probability`: the probability that a run of X beats a
  run of Y on a task drawn at random (ties count half), the mean over the
  shared tasks of :func:`~ldectl.evaluation.stats.probability_of_improvement`,
  with a stratified bootstrap CI;
- :func:`performance_profile`: the fraction of runs whose score passes each
  threshold τ, with a stratified bootstrap band.

Randomness only from ``np.random.default_rng(seed)``. The primitives (IQM,
the pairwise score) are those of :mod:`ldectl.evaluation.stats`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ldectl.evaluation.stats import CONFIDENCE, IQM_TRIM, N_BOOT, interquartile_mean, probability_of_improvement

Tasks = Mapping[str, ArrayLike]
"""Task name -> one score per run, shape ``(n_runs,)``; non-finite scores are dropped."""


def _finite_tasks(tasks: Tasks) -> dict[str, np.ndarray]:
    out = {}
    for name, values in tasks.items():
        array = np.asarray(values, dtype=float).ravel()
        array = array[np.isfinite(array)]
        if array.size:
            out[name] = array
    return out


def _resample(tasks: Mapping[str, np.ndarray], n_boot: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Each task's runs resampled with replacement: ``{task: (n_boot, n_runs)}``."""
    return {name: values[rng.integers(0, values.size, size=(n_boot, values.size))] for name, values in tasks.items()}


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    """IQM of each row of ``(n_boot, n)``: the mean of the values left after cutting floor(n/4) from each end."""
    from scipy.stats import trim_mean

    return np.asarray(trim_mean(samples, IQM_TRIM, axis=1), dtype=float)


def _interval(distribution: np.ndarray) -> list[float]:
    tail = (1.0 - CONFIDENCE) / 2.0
    return [float(np.quantile(distribution, tail)), float(np.quantile(distribution, 1.0 - tail))]


def aggregate_iqm(tasks: Tasks, n_boot: int = N_BOOT, seed: int = 0) -> dict[str, Any]:
    """IQM over every run of every task with a stratified bootstrap CI.

    Returns ``{"iqm", "mean", "ci95": [lo, hi], "n_runs", "n_tasks"}``; with no
    finite score the numbers are ``None`` and the counts 0.
    """
    finite = _finite_tasks(tasks)
    if not finite:
        return {"iqm": None, "mean": None, "ci95": None, "n_runs": 0, "n_tasks": 0}
    pooled = np.concatenate(list(finite.values()))
    point = interquartile_mean(pooled)
    if np.all(pooled == pooled[0]):
        ci = [point, point]
    else:
        samples = _resample(finite, n_boot, np.random.default_rng(seed))
        ci = _interval(_iqm_rows(np.concatenate(list(samples.values()), axis=1)))
    return {"iqm": point, "mean": float(pooled.mean()), "ci95": ci, "n_runs": int(pooled.size), "n_tasks": len(finite)}


def _pairwise(x: np.ndarray, y: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """P(X beats Y) per bootstrap row: x ``(n_boot, n)``, y ``(n_boot, m)`` -> ``(n_boot,)``."""
    difference = x[:, :, None] - y[:, None, :]
    better = difference > 0 if higher_is_better else difference < 0
    tied = difference == 0
    return (better.mean(axis=(1, 2)) + 0.5 * tied.mean(axis=(1, 2))).astype(float)


def improvement_probability(
    x_tasks: Tasks, y_tasks: Tasks, higher_is_better: bool = True, n_boot: int = N_BOOT, seed: int = 0
) -> dict[str, Any]:
    """P(X > Y) averaged over the tasks both have, with a stratified bootstrap CI.

    Returns ``{"probability", "ci95", "n_tasks"}`` (``None`` values and 0 without a shared task).
    """
    x, y = _finite_tasks(x_tasks), _finite_tasks(y_tasks)
    shared = [name for name in x if name in y]
    if not shared:
        return {"probability": None, "ci95": None, "n_tasks": 0}
    point = float(np.mean([probability_of_improvement(x[t], y[t], higher_is_better) for t in shared]))
    rng = np.random.default_rng(seed)
    xs = _resample({t: x[t] for t in shared}, n_boot, rng)
    ys = _resample({t: y[t] for t in shared}, n_boot, rng)
    distribution = np.mean([_pairwise(xs[t], ys[t], higher_is_better) for t in shared], axis=0)
    return {"probability": point, "ci95": _interval(distribution), "n_tasks": len(shared)}


def performance_profile(
    tasks: Tasks, thresholds: Sequence[float], higher_is_better: bool = True, n_boot: int = N_BOOT, seed: int = 0
) -> dict[str, Any]:
    """Fraction of runs (pooled over tasks, each task weighted by its runs) scoring above each τ (below, when lower
    is better; ties pass), with a stratified bootstrap 95 % band.

    Returns ``{"tau": [...], "fraction": [...], "lo": [...], "hi": [...], "n_runs"}``.
    """
    taus = np.asarray(thresholds, dtype=float)
    finite = _finite_tasks(tasks)
    empty = [None] * taus.size
    if not finite:
        return {"tau": taus.tolist(), "fraction": empty, "lo": empty, "hi": empty, "n_runs": 0}

    def passing(values: np.ndarray) -> np.ndarray:  # (..., n) -> (..., n_tau)
        compare = values[..., None] >= taus if higher_is_better else values[..., None] <= taus
        return compare.mean(axis=-2)

    pooled = np.concatenate(list(finite.values()))
    samples = np.concatenate(list(_resample(finite, n_boot, np.random.default_rng(seed)).values()), axis=1)
    boot = passing(samples)  # (n_boot, n_tau)
    tail = (1.0 - CONFIDENCE) / 2.0
    return {"tau": taus.tolist(), "fraction": passing(pooled).tolist(),
            "lo": np.quantile(boot, tail, axis=0).tolist(), "hi": np.quantile(boot, 1.0 - tail, axis=0).tolist(),
            "n_runs": int(pooled.size)}
