"""The figures of ``ldectl report``, each drawn from its part of the report payload (``ldectl.sweep.results``).

- :func:`plot_learning_curves`: one row per training scenario, held-out
  completion and smoothed swarm reward against frames, one line per series
  with its band over seeds;
- :func:`plot_scenario_bars`: the paper's figure 7, collision and completion
  per scenario, IQM over seeds with 95 % CIs, the reference controllers as
  grey ticks;
- :func:`plot_random_bars`: the random-scenario metrics per learner, the
  paper's value as a black diamond where it gives one;
- :func:`plot_aggregates`: rliable's interval plot (IQM and CI over all
  scenarios and seeds) and the probability of improvement;
- :func:`plot_profiles`: performance profiles with their bands;
- :func:`plot_ablation`: response time and completion per reward preset;
- :func:`plot_generalisation`: completion and collision against swarm size.

Only drawing happens here; every number comes from the payload.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ldectl.report import require_matplotlib
from ldectl.report.style import ALGO_COLORS, RC_PARAMS, algo_label, colors_for, display_scale, metric_label

REFERENCE_MARKERS = {"straight": "x", "apf": "+", "cbf": "1", "orca": "2"}
PRESET_COLORS = {"A": "#0072B2", "B": "#56B4E9", "C": "#E69F00", "D": "#D55E00", "E": "#7F7F7F"}


def _plt() -> Any:
    require_matplotlib()
    import matplotlib.pyplot as plt

    return plt


def _colors(series: Sequence[str]) -> list[str]:
    if series and all(s in PRESET_COLORS for s in series):
        return [PRESET_COLORS[s] for s in series]
    return colors_for(s.split(" ")[0] for s in series)


def _label(series: str) -> str:
    return f"preset {series}" if series in PRESET_COLORS else " ".join([algo_label(series.split(" ")[0]), *series.split(" ")[1:]])


def _save(fig: Any, plt: Any, out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    plt.close(fig)
    return out


def _centre_and_errors(summary: Mapping[str, Any] | None, metric: str, centre: str = "iqm") -> tuple[float, float, float]:
    if not summary or summary.get(centre) is None:
        return float("nan"), 0.0, 0.0
    scale = display_scale(metric)
    value = summary[centre] * scale
    lo, hi = (summary.get("ci95") or [summary[centre], summary[centre]])
    return value, max(value - lo * scale, 0.0), max(hi * scale - value, 0.0)


def _legend_above(fig: Any, axes: Any, ncol: int = 5) -> None:
    handles, labels = [], []
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=min(ncol, max(len(labels), 1)), frameon=False)


def _annotate(ax: Any, positions: Any, values: np.ndarray, err_hi: Sequence[float], numbers: bool) -> None:
    """Write each bar's value above it (so a bar of height 0 still reads as 0), or n/a where undefined."""
    for position, value, up in zip(positions, values, err_hi, strict=True):
        if not np.isfinite(value):
            ax.text(position, 0.0, "n/a", ha="center", va="bottom", fontsize=6, color="grey")
        elif numbers:
            ax.text(position, value + up, f"{value:.3g}", ha="center", va="bottom", fontsize=6)


def plot_learning_curves(grid: Mapping[str, Mapping[str, Any]], out: Path, title: str) -> Path:
    """``grid``: training scenario -> series -> {"completion": band, "swarm_reward": band}."""
    plt = _plt()
    scenarios = list(grid)
    series = list(dict.fromkeys(s for by_series in grid.values() for s in by_series))
    colors = dict(zip(series, _colors(series), strict=True))
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(len(scenarios), 2, figsize=(8.0, 2.3 * len(scenarios) + 0.4), squeeze=False)
        for row, scenario in enumerate(scenarios):
            for col, (curve, ylabel, scale) in enumerate((("completion", "held-out completion (%)", 100.0),
                                                          ("swarm_reward", "swarm episode reward", 1.0))):
                ax = axes[row, col]
                for name, curves in grid[scenario].items():
                    b = curves.get(curve)
                    if not b:
                        continue
                    x = np.asarray(b["x"])
                    ax.plot(x, np.asarray(b["mean"]) * scale, color=colors[name], label=_label(name),
                            marker="o" if x.size <= 30 else None, markersize=3)
                    if b["n_runs"] > 1:
                        ax.fill_between(x, np.asarray(b["lo"]) * scale, np.asarray(b["hi"]) * scale, color=colors[name],
                                        alpha=0.2, linewidth=0)
                if curve == "completion":
                    ax.set_ylim(-3.0, 103.0)
                else:
                    ax.axhline(0.0, color="black", linewidth=0.6, alpha=0.6)
                ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
                ax.set_ylabel(ylabel)
                ax.set_title(scenario.upper() if scenario[:1] == "s" and scenario[1:].isdigit() else scenario, loc="left")
                if row == len(scenarios) - 1:
                    ax.set_xlabel("environment frames")
        fig.suptitle(f"{title} (line: mean over seeds, band: their range)", y=1.0)
        fig.tight_layout(rect=(0, 0, 1, 0.97))
        _legend_above(fig, axes)
        return _save(fig, plt, out)


def _grouped_bars(
    ax: Any, groups: Sequence[str], series: Sequence[str], colors: Sequence[str], get: Any, metric: str,
    references: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups), dtype=float)
    for k, (name, color) in enumerate(zip(series, colors, strict=True)):
        triples = [_centre_and_errors(get(group, name), metric) for group in groups]
        values = np.array([t[0] for t in triples])
        ax.bar(x - 0.4 + width * (k + 0.5), np.nan_to_num(values), width * 0.9, color=color, edgecolor="black", linewidth=0.4,
               yerr=[[t[1] for t in triples], [t[2] for t in triples]], error_kw={"elinewidth": 0.8, "capsize": 2.0},
               label=_label(name))
        _annotate(ax, x - 0.4 + width * (k + 0.5), values, [t[2] for t in triples], len(groups) * len(series) <= 24)
    for name, by_group in (references or {}).items():
        values = [_centre_and_errors(by_group.get(group), metric, "mean")[0] for group in groups]
        ax.scatter(x, values, marker=REFERENCE_MARKERS.get(name, "_"), s=60, color=ALGO_COLORS.get(name, "#555555"), zorder=5,
                   label=name, linewidths=1.5)
    ax.set_xticks(x)
    ax.set_xticklabels([g.upper() if g[:1] == "s" and g[1:].isdigit() else g for g in groups])
    ax.set_ylabel(metric_label(metric))
    if metric.endswith("_rate"):
        ax.set_ylim(0.0, 105.0)
    else:
        ax.set_ylim(bottom=0.0)
    ax.grid(axis="x", visible=False)


def plot_scenario_bars(comparison: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """Figure 7: per scenario, each learner's IQM over seeds with its 95 % CI; reference controllers as ticks."""
    plt = _plt()
    scenarios, series = comparison["scenarios"], comparison["series"]
    per = comparison["per_scenario"]
    refs = {name: {s: comparison["references"].get(s, {}).get(name) for s in scenarios}
            for name in {n for r in comparison["references"].values() for n in r}}
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(len(metrics), 1, figsize=(max(4.5, 1.2 + 0.35 * len(series) * len(scenarios)),
                                                           2.6 * len(metrics)), squeeze=False, sharex=True)
        for ax, metric in zip(axes[:, 0], metrics, strict=True):
            _grouped_bars(ax, scenarios, series, _colors(series),
                          lambda s, name, metric=metric: (per.get(s, {}).get(name) or {}).get(metric), metric,
                          {n: {s: (v or {}).get(metric) for s, v in r.items()} for n, r in sorted(refs.items())})
        axes[-1, 0].set_xlabel("scenario")
        fig.tight_layout()
        _legend_above(fig, axes)
        return _save(fig, plt, out)


def plot_random_bars(comparison: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """The random-scenario table as bars: one panel per metric, learners then references; the paper's value as ◆."""
    plt = _plt()
    series = [s for s in comparison["series"] if s in comparison["random"]]
    refs = comparison["references"].get("random", {})
    paper = {(c["subject"], c["metric"]): c for c in comparison["paper"] if c["part"] == "random"}
    names = series + list(refs)
    colors = _colors(series) + [ALGO_COLORS.get(n, "#999999") for n in refs]
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(1, len(metrics), figsize=(2.1 * len(metrics) + 0.6, 3.0), squeeze=False)
        for ax, metric in zip(axes[0], metrics, strict=True):
            x = np.arange(len(names), dtype=float)
            triples = [_centre_and_errors(comparison["random"][n].get(metric), metric) for n in series]
            triples += [_centre_and_errors(refs[n].get(metric), metric, "mean") for n in refs]
            values = np.array([t[0] for t in triples])
            ax.bar(x, np.nan_to_num(values), 0.7, color=colors, edgecolor="black", linewidth=0.4,
                   yerr=[[t[1] for t in triples], [t[2] for t in triples]], error_kw={"elinewidth": 0.8, "capsize": 2.0},
                   hatch=None)
            _annotate(ax, x, values, [t[2] for t in triples], True)
            for i, name in enumerate(names):
                claim = paper.get((name, metric))
                if claim is not None:
                    value = claim.get("value", (claim.get("pm") or [None])[0])
                    ax.scatter([i], [value * display_scale(metric)], marker="D", color="black", s=22, zorder=5,
                               label="paper" if i == 0 or "paper" not in ax.get_legend_handles_labels()[1] else None)
            ax.set_xticks(x)
            ax.set_xticklabels([_label(n) for n in names], rotation=35, ha="right")
            ax.set_title(metric_label(metric), fontsize=9)
            ax.grid(axis="x", visible=False)
        fig.tight_layout()
        _legend_above(fig, axes)
        return _save(fig, plt, out)


def plot_aggregates(comparison: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """IQM over all scenarios and seeds with stratified-bootstrap CIs; probability of improvement of the first learner."""
    plt = _plt()
    series = comparison["series"]
    colors = _colors(series)
    improvement = comparison.get("improvement") or {}
    with plt.rc_context(RC_PARAMS):
        columns = len(metrics) + (1 if improvement else 0)
        fig, axes = plt.subplots(1, columns, figsize=(3.0 * columns, 0.5 + 0.45 * max(len(series), 2)), squeeze=False)
        y = np.arange(len(series))[::-1]
        for ax, metric in zip(axes[0][: len(metrics)], metrics, strict=True):
            for yi, name, color in zip(y, series, colors, strict=True):
                summary = comparison["aggregate"][metric][name]
                value, lo, hi = _centre_and_errors(summary, metric)
                if np.isfinite(value):
                    ax.barh(yi, lo + hi, left=value - lo, height=0.6, color=color, alpha=0.75)
                    ax.plot([value, value], [yi - 0.3, yi + 0.3], color="black", linewidth=1.5)
            ax.set_yticks(y)
            ax.set_yticklabels([_label(s) for s in series])
            ax.set_xlabel(f"IQM {metric_label(metric)}")
            ax.set_xlim(-2.0, 102.0) if metric.endswith("_rate") else None
        if improvement:
            ax = axes[0, -1]
            rows = [(metric, pair, v) for metric in metrics for pair, v in improvement.get(metric, {}).items()]
            ys = np.arange(len(rows))[::-1]
            for yi, (_, _, v) in zip(ys, rows, strict=True):
                if v["probability"] is not None:
                    lo, hi = v["ci95"]
                    ax.barh(yi, hi - lo, left=lo, height=0.6, color="#999999", alpha=0.6)
                    ax.plot([v["probability"]] * 2, [yi - 0.3, yi + 0.3], color="black", linewidth=1.5)
            ax.axvline(0.5, color="black", linestyle=":", linewidth=0.8)
            ax.set_yticks(ys)
            ax.set_yticklabels([f"{_label(p.split(' > ')[0])} > {_label(p.split(' > ')[1])}\n({metric_label(m).split(' (')[0]})"
                                for m, p, _ in rows], fontsize=7)
            ax.set_xlim(0.0, 1.0)
            ax.set_xlabel("P(improvement)")
        fig.tight_layout()
        return _save(fig, plt, out)


def plot_profiles(comparison: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """Performance profiles: the fraction of runs (all scenarios and seeds) at or past each threshold, with a band."""
    plt = _plt()
    series = comparison["series"]
    colors = _colors(series)
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.0), squeeze=False)
        for ax, metric in zip(axes[0], metrics, strict=True):
            for name, color in zip(series, colors, strict=True):
                profile = comparison["profiles"][metric][name]
                if not profile["n_runs"]:
                    continue
                tau = np.asarray(profile["tau"]) * display_scale(metric)
                ax.plot(tau, profile["fraction"], color=color, label=_label(name), drawstyle="steps-post")
                ax.fill_between(tau, profile["lo"], profile["hi"], color=color, alpha=0.2, step="post", linewidth=0)
            better = "≥" if not metric.startswith("collision") else "≤"
            ax.set_xlabel(f"threshold τ: {metric_label(metric)}")
            ax.set_ylabel(f"fraction of runs with score {better} τ")
            ax.set_ylim(-0.02, 1.02)
        fig.tight_layout()
        _legend_above(fig, axes)
        return _save(fig, plt, out)


def plot_ablation(ablation: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """Paper figure 6: response time and completion per scenario, one bar per reward preset."""
    plt = _plt()
    scenarios, presets, per = ablation["scenarios"], ablation["presets"], ablation["per_scenario"]
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(len(metrics), 1, figsize=(max(4.5, 1.2 + 0.35 * len(presets) * len(scenarios)),
                                                           2.6 * len(metrics)), squeeze=False, sharex=True)
        for ax, metric in zip(axes[:, 0], metrics, strict=True):
            _grouped_bars(ax, scenarios, presets, _colors(presets),
                          lambda s, p, metric=metric: (per.get(s, {}).get(p) or {}).get(metric), metric)
        axes[-1, 0].set_xlabel("scenario")
        fig.tight_layout()
        _legend_above(fig, axes)
        return _save(fig, plt, out)


def plot_generalisation(general: Mapping[str, Any], out: Path, metrics: Sequence[str]) -> Path:
    """Completion and collision against the number of drones flown, for policies trained on ``trained_on``."""
    plt = _plt()
    formations = general["formations"]
    sizes = [general["drones"][f] for f in formations]
    x = np.arange(len(formations), dtype=float)  # evenly spaced: 9 and 12 drones would overlap on a linear axis
    series = list(dict.fromkeys(s for f in formations for s in general["per_formation"].get(f, {})))
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(1, len(metrics), figsize=(3.8 * len(metrics), 3.0), squeeze=False)
        for ax, metric in zip(axes[0], metrics, strict=True):
            for name, color in zip(series, _colors(series), strict=True):
                triples = [_centre_and_errors(general["per_formation"][f].get(name, {}).get(metric), metric) for f in formations]
                ax.errorbar(x, [t[0] for t in triples], yerr=[[t[1] for t in triples], [t[2] for t in triples]], color=color,
                            marker="o", capsize=3, label=_label(name))
            refs = {n for f in formations for n in general["references"].get(f, {})}
            for name in sorted(refs):
                values = [_centre_and_errors(general["references"][f].get(name, {}).get(metric), metric, "mean")[0]
                          for f in formations]
                ax.plot(x, values, linestyle="--", marker=REFERENCE_MARKERS.get(name, "."), color=ALGO_COLORS.get(name, "#777"),
                        label=name)
            ax.set_xticks(x)
            ax.set_xticklabels([f"{n}\n{f}" for n, f in zip(sizes, formations, strict=True)], fontsize=7)
            ax.set_xlabel(f"drones flown (trained on {', '.join(general['trained_on'])})")
            ax.set_ylabel(metric_label(metric))
            ax.set_ylim(-3.0, 103.0) if metric.endswith("_rate") else None
        fig.tight_layout()
        _legend_above(fig, axes)
        return _save(fig, plt, out)
