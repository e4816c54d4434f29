"""The numbers of a comparison, as the JSON-ready pieces of the ``compare --json`` payload.

- an entry: per metric, mean, std and bootstrap CI over its episodes
  (``stats.summarize``);
- a seed group: per metric, the interquartile mean over seeds with a
  bootstrap CI over seeds (``stats.seed_group_summary``), and each member's
  own mean;
- paired against a baseline: per metric, the mean difference (entry −
  baseline) over the common episodes, a paired bootstrap CI and the
  probability of improvement in the metric's direction.

Metric keys are the aggregate names of docs/metrics.md plus ``episode_reward``, in the
order of ``stats.HIGHER_IS_BETTER`` (:func:`metric_order`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ldectl.errors import UsageError
from ldectl.evaluation.compare.backend import EntryResult
from ldectl.evaluation.stats import HIGHER_IS_BETTER, N_BOOT, paired_difference, seed_group_summary, summarize


def validate_metrics(metrics: Sequence[str] | None) -> list[str] | None:
    """``metrics`` if each is a docs/metrics.md key (or ``episode_reward``), else UsageError naming the valid ones."""
    if not metrics:
        return None
    unknown = [m for m in metrics if m not in HIGHER_IS_BETTER]
    if unknown:
        raise UsageError(f"unknown metric {', '.join(unknown)}", "--metric", f"use one of: {', '.join(HIGHER_IS_BETTER)}")
    return list(metrics)


def metric_order(keys: Sequence[str] | set[str]) -> list[str]:
    """docs/metrics.md order (the ``HIGHER_IS_BETTER`` table) first, then any other keys sorted."""
    known = [k for k in HIGHER_IS_BETTER if k in keys]
    return known + sorted(k for k in keys if k not in HIGHER_IS_BETTER)


def _summaries(records: Mapping[str, np.ndarray], n_boot: int) -> dict[str, Any]:
    return {
        metric: summarize(np.asarray(records[metric], dtype=float).ravel(), n_boot=n_boot)
        for metric in metric_order(set(records))
    }


def paired_metrics(
    entry: Mapping[str, np.ndarray], baseline: Mapping[str, np.ndarray], n_boot: int = N_BOOT
) -> dict[str, Any]:
    """Per-metric paired difference (entry − baseline) over the same episodes.

    ``entry`` and ``baseline`` map metric keys to per-episode arrays ``(episodes,)``
    in the same episode order. Each value is ``stats.paired_difference``'s dict
    plus ``higher_is_better``, the direction ``prob_improvement`` was scored in.
    """
    out: dict[str, Any] = {}
    for metric in metric_order(set(entry) & set(baseline)):
        higher = HIGHER_IS_BETTER.get(metric, True)
        diff = paired_difference(
            np.asarray(entry[metric], dtype=float).ravel(),
            np.asarray(baseline[metric], dtype=float).ravel(),
            higher_is_better=higher,
            n_boot=n_boot,
        )
        out[metric] = {**diff, "higher_is_better": higher}
    return out


def entry_payload(result: EntryResult, n_boot: int) -> dict[str, Any]:
    """One item of ``entries``: who the entry is, where its records came from, its summaries."""
    entry = result.entry
    return {
        "entry": entry.ref,
        "label": entry.label,
        "policy": result.policy_name,
        "run_id": entry.run_id,
        "algo": entry.algo,
        "shield": entry.shield,
        "seed": None if entry.run is None else entry.run.manifest.get("seed"),
        "eval_id": result.eval_id,
        "reused": result.reused,
        "metrics": _summaries(result.records, n_boot),
    }


def group_payload(label: str, members: Sequence[EntryResult], n_boot: int) -> dict[str, Any]:
    """One item of ``groups``: a seed group's members and, per metric, its summary over seeds.

    Each member counts with its mean over the episodes where the metric is
    defined; a member where it never is counts as NaN (``None`` in ``per_seed``).
    """
    metrics: dict[str, Any] = {}
    per_seed: dict[str, list[float | None]] = {}
    keys = set.intersection(*(set(m.records) for m in members))
    for metric in metric_order(keys):
        values = []
        for member in members:
            finite = np.asarray(member.records[metric], dtype=float).ravel()
            finite = finite[np.isfinite(finite)]
            values.append(float(finite.mean()) if finite.size else float("nan"))
        per_seed[metric] = [v if np.isfinite(v) else None for v in values]
        metrics[metric] = seed_group_summary(np.asarray(values), n_boot=n_boot)
    first = members[0].entry
    return {
        "label": label,
        "algo": first.algo,
        "shield": first.shield,
        "members": [m.entry.ref for m in members],
        "run_ids": [m.entry.run_id for m in members],
        "seeds": [m.entry.run.manifest.get("seed") for m in members],
        "metrics": metrics,
        "per_seed": per_seed,
    }


def unique_labels(labels: Sequence[str]) -> list[str]:
    """``labels`` with repeats numbered: ``a``, ``a #2``, ``a #3``."""
    counts: dict[str, int] = {}
    out = []
    for label in labels:
        counts[label] = counts.get(label, 0) + 1
        out.append(label if counts[label] == 1 else f"{label} #{counts[label]}")
    return out
