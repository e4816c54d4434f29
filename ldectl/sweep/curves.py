"""Learning curves of a sweep's runs: each run's ``metrics.jsonl`` read into series, and seeds banded together.

Two series per run: the held-out completion rate against frames (``eval``
records) and the swarm episode reward against frames (``train`` records,
smoothed over ``SMOOTH_RECORDS`` records). A ``resume`` marker drops the
records a crash left past the checkpoint the run resumed from. Seeds of one
series are put on a common frame grid over the overlap of their ranges:
the mean, and a band, the interquartile range with four seeds or more, the
min-max range below that (as ``ldectl plot curves`` draws them).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

SMOOTH_RECORDS = 10
"""Trailing moving-average window over ``train`` records (each the mean of the episodes that ended in one step)."""

GRID_POINTS = 100
"""Points of the common frame grid a band is drawn on."""

CURVES = ("completion", "swarm_reward")


def run_series(records: Iterable[Mapping[str, Any]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{"completion": (frames, rate), "swarm_reward": (frames, reward)}`` of one run, frames increasing."""
    points: dict[str, list[tuple[float, float]]] = {name: [] for name in CURVES}
    for record in records:
        kind = record.get("kind")
        frames = record.get("frames")
        if not isinstance(frames, (int, float)):
            continue
        if kind == "resume":  # records past the resumed checkpoint came from a crash
            for name in CURVES:
                points[name] = [p for p in points[name] if p[0] <= frames]
        elif kind == "eval" and _number(record.get("completion_rate")) is not None:
            points["completion"].append((float(frames), float(record["completion_rate"])))
        elif kind == "train" and _number(record.get("swarm_reward")) is not None:
            points["swarm_reward"].append((float(frames), float(record["swarm_reward"])))
    out = {}
    for name, found in points.items():
        if not found:
            continue
        found.sort()
        x, y = (np.asarray(v, dtype=float) for v in zip(*found, strict=True))
        out[name] = (x, _smooth(y, SMOOTH_RECORDS) if name == "swarm_reward" else y)
    return out


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value) else None


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    cumulative = np.cumsum(np.insert(y, 0, 0.0))
    start = np.maximum(np.arange(y.size) + 1 - window, 0)
    return (cumulative[1:] - cumulative[start]) / (np.arange(y.size) + 1 - start)


def band(series: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any] | None:
    """Mean and band of several runs' ``(x, y)`` on a common grid; None when they do not overlap."""
    series = [(x, y) for x, y in series if x.size]
    if not series:
        return None
    if len(series) == 1:
        x, y = series[0]
        return {"x": x.tolist(), "mean": y.tolist(), "lo": y.tolist(), "hi": y.tolist(), "n_runs": 1}
    lo_x, hi_x = max(x[0] for x, _ in series), min(x[-1] for x, _ in series)
    if hi_x <= lo_x:
        return None
    grid = np.linspace(lo_x, hi_x, GRID_POINTS)
    stacked = np.stack([np.interp(grid, x, y) for x, y in series])
    lower, upper = (np.percentile(stacked, [25, 75], axis=0) if len(series) >= 4
                    else (stacked.min(axis=0), stacked.max(axis=0)))
    return {"x": grid.tolist(), "mean": stacked.mean(axis=0).tolist(), "lo": np.asarray(lower).tolist(),
            "hi": np.asarray(upper).tolist(), "n_runs": len(series)}


def first_positive_episode(records: Iterable[Mapping[str, Any]]) -> float | None:
    """The training episode at which the smoothed swarm reward first turns positive (None if it never does)."""
    episodes, rewards = [], []
    for record in records:
        if record.get("kind") == "train" and _number(record.get("swarm_reward")) is not None:
            episodes.append(float(record.get("episodes") or 0))
            rewards.append(float(record["swarm_reward"]))
    if not rewards:
        return None
    smoothed = _smooth(np.asarray(rewards), SMOOTH_RECORDS)
    positive = np.flatnonzero(smoothed > 0)
    return episodes[int(positive[0])] if positive.size else None
