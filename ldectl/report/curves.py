"""Training curves from runs' ``metrics.jsonl``: rewards per episode, held-out evals per frame.

Four panels, after the paper's training figure: (a) mean per-drone episode
reward and (b) swarm episode reward against training episodes, (c) held-out
completion rate and (d) held-out collision rate against environment frames.
Runs overlay in one figure. Runs that differ only by seed (a seed group,
:func:`ldectl.evaluation.compare.seed_groups.group_by_seed`) are drawn as one
line, the mean over seeds on a common grid, with a shaded band: the
inter-quartile range with four seeds or more, the min–max range below that.
This module only draws: :func:`curves_from_records` sorts one run's records
into the panels and :func:`plot_training_curves` draws the lines it is
given (``ldectl plot curves`` reads the runs and groups them in
``ldectl.cli.plot_sources``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ldectl.errors import UsageError
from ldectl.report import require_matplotlib
from ldectl.report.style import RC_PARAMS, algo_label, colors_for

# Record keys as the trainer writes them (see ldectl.training); the first key
# present wins, so older logs with other spellings still plot.
TRAIN_X_KEYS = ("episodes", "episode")
DRONE_REWARD_KEYS = ("drone_reward", "reward_per_drone", "mean_drone_reward")
SWARM_REWARD_KEYS = ("swarm_reward", "team_reward", "episode_reward")
EVAL_X_KEYS = ("frames", "steps", "step")
COMPLETION_KEYS = ("completion_rate",)
COLLISION_KEYS = ("collision_rate",)

PANELS = (
    ("drone", "training episode", "per-drone episode reward"),
    ("swarm", "training episode", "swarm episode reward"),
    ("completion", "environment frames", "eval completion rate (%)"),
    ("collision", "environment frames", "eval collision rate (%)"),
)


@dataclass
class RunCurves:
    """One run's curves: ``panel -> (x, y)`` arrays of equal length, x increasing."""

    label: str
    algo: str
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def _pick(record: Mapping[str, Any], keys: Sequence[str]) -> float | None:
    for key in keys:
        value = record.get(key)
        if isinstance(value, Mapping):  # {"mean": ...} summaries
            value = value.get("mean")
        if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value):
            return float(value)
    return None


def _series(points: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    if not points:
        return np.empty(0), np.empty(0)
    points.sort(key=lambda p: p[0])
    xs, ys = zip(*points, strict=True)
    return np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)


def curves_from_records(records: Sequence[Mapping[str, Any]], label: str, algo: str) -> RunCurves:
    """Sort a metrics log into the four panels; records without the needed keys are skipped."""
    points: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in PANELS}
    for record in records:
        kind = record.get("kind", "train")
        if kind == "eval":
            x = _pick(record, EVAL_X_KEYS)
            if x is None:
                continue
            for name, keys, scale in (("completion", COMPLETION_KEYS, 100.0), ("collision", COLLISION_KEYS, 100.0)):
                y = _pick(record, keys)
                if y is not None:
                    points[name].append((x, y * scale))
        elif kind == "train":
            x = _pick(record, TRAIN_X_KEYS)
            if x is None:
                continue
            for name, keys in (("drone", DRONE_REWARD_KEYS), ("swarm", SWARM_REWARD_KEYS)):
                y = _pick(record, keys)
                if y is not None:
                    points[name].append((x, y))
    return RunCurves(label, algo, {name: _series(p) for name, p in points.items() if p})


def _band(members: Sequence[RunCurves], panel: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Mean and band of a seed group on a common x grid (the overlap of the members' ranges)."""
    series = [m.curves[panel] for m in members if panel in m.curves and m.curves[panel][0].size]
    if not series:
        return None
    if len(series) == 1:
        x, y = series[0]
        return x, y, y, y
    lo_x = max(x[0] for x, _ in series)
    hi_x = min(x[-1] for x, _ in series)
    if hi_x <= lo_x:
        return None
    count = max(min(max(x.size for x, _ in series), 400), 2)
    grid = np.linspace(lo_x, hi_x, count)
    stacked = np.stack([np.interp(grid, x, y) for x, y in series])
    if len(series) >= 4:
        lower, upper = np.percentile(stacked, [25, 75], axis=0)
    else:
        lower, upper = stacked.min(axis=0), stacked.max(axis=0)
    return grid, stacked.mean(axis=0), lower, upper


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (window clipped at the start), shape kept."""
    if window <= 1 or y.size < 3:
        return y
    cumulative = np.cumsum(np.insert(y, 0, 0.0))
    out = np.empty_like(y)
    for i in range(y.size):
        start = max(0, i + 1 - window)
        out[i] = (cumulative[i + 1] - cumulative[start]) / (i + 1 - start)
    return out


def plot_training_curves(
    lines: Sequence[Sequence[RunCurves]],
    out: Path | str,
    *,
    smooth: int = 1,
    title: str | None = None,
) -> Path:
    """Draw the four panels; each item of ``lines`` is one run, or several seeds drawn as a band."""
    require_matplotlib()
    import matplotlib.pyplot as plt

    if not any(panel for group in lines for run in group for panel in run.curves):
        raise UsageError(
            "the runs' metrics.jsonl hold no reward or eval records",
            ", ".join(run.label for group in lines for run in group),
            "train the runs first (`ldectl train`)",
        )
    colors = colors_for(group[0].algo for group in lines)
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(2, 2, figsize=(8.0, 5.6))
        for ax, (panel, xlabel, ylabel), letter in zip(axes.ravel(), PANELS, "abcd", strict=True):
            drawn = False
            for group, color in zip(lines, colors, strict=True):
                label = _line_label(group)
                band = _band(group, panel)
                if band is None:
                    continue
                x, mean, lower, upper = band
                window = smooth if panel in ("drone", "swarm") else 1
                marker = "o" if panel in ("completion", "collision") and x.size <= 60 else None
                ax.plot(x, _smooth(mean, window), color=color, label=label, marker=marker, markersize=3)
                if len(group) > 1:
                    ax.fill_between(x, _smooth(lower, window), _smooth(upper, window), color=color, alpha=0.2, linewidth=0)
                drawn = True
            if panel in ("drone", "swarm"):
                ax.axhline(0.0, color="black", linewidth=0.6, alpha=0.6)
            if panel in ("completion", "collision"):
                ax.set_ylim(-2.0, 102.0)
                ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
            if not drawn:
                ax.text(0.5, 0.5, "no records yet", ha="center", va="center", transform=ax.transAxes, color="grey")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.set_title(f"({letter})", loc="left")
        handles, labels = [], []
        for ax in axes.ravel():
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 4), frameon=False)
        if title:
            fig.suptitle(title, y=1.03)
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.94))
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format="png")
        plt.close(fig)
    return out


def _line_label(group: Sequence[RunCurves]) -> str:
    if len(group) == 1:
        return group[0].label
    return f"{algo_label(group[0].algo)} ({len(group)} seeds)"

