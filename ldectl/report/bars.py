"""Grouped bar charts with 95 % confidence intervals from a compare payload.

One panel per metric. Within a panel the bars are grouped by scenario (one
group for a single-scenario compare, s1…s8 for ``--scenario all-paper``, the
layout of the paper's collision-rate figure), one bar per series. A series is
a seed group (its IQM over seeds, CI over seeds) or an entry outside any group
(its mean over episodes, CI over episodes), as :func:`plot_series` picks them
from the payload, so the figure and the text table show the same rows.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ldectl.errors import UsageError
from ldectl.report import require_matplotlib
from ldectl.report.style import RC_PARAMS, colors_for, display_scale, metric_label

DEFAULT_METRICS = ("collision_rate", "completion_rate")


@dataclass(frozen=True)
class Bar:
    """One bar: centre value and CI bounds in stored units (None = undefined)."""

    value: float | None
    lo: float | None
    hi: float | None


@dataclass
class Series:
    """One row of the comparison (an entry or a seed group) across scenarios."""

    label: str
    algo: str
    bars: dict[tuple[str, str], Bar]  # (scenario, metric) -> bar


def load_compare_json(path: Path | str) -> dict[str, Any]:
    """A compare payload saved from ``ldectl compare --json`` (UsageError if it is not one)."""
    fix = "save it with `ldectl compare ... --json > FILE`"
    try:
        payload = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}", "--from", fix) from None
    except ValueError as exc:
        raise UsageError(f"{path} is not JSON: {exc}", "--from", fix) from None
    if not isinstance(payload, dict):
        raise UsageError(f"{path} holds no JSON object", "--from", fix)
    scenario_payloads(payload)  # refuses JSON of another command
    return payload


def scenario_payloads(payload: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """``{scenario: single-scenario payload}`` for an all-paper or a single compare payload."""
    if "scenarios" in payload:
        scenarios = payload["scenarios"]
        if not isinstance(scenarios, Mapping) or not scenarios:
            raise UsageError(
                "compare JSON has an empty 'scenarios' object", "--from", "save the output of `ldectl compare --json`"
            )
        return dict(scenarios)
    if "entries" not in payload:
        raise UsageError(
            "JSON is not a compare result (no 'entries' or 'scenarios')", "--from", "save the output of `ldectl compare --json`"
        )
    return {str(payload.get("scenario") or "scenario"): payload}


def plot_series(payload: Mapping[str, Any], per_seed: bool = False) -> list[Series]:
    """The series to draw, in entry order: seed groups replace their members unless ``per_seed``."""
    series: dict[str, Series] = {}
    for scenario, single in scenario_payloads(payload).items():
        grouped = {member for group in single.get("groups") or [] for member in group.get("members", [])}
        rows: list[tuple[str, str, Mapping[str, Any], str, str, str]] = []
        emitted_groups: set[str] = set()
        groups_by_member = {m: g for g in single.get("groups") or [] for m in g.get("members", [])}
        for entry in single.get("entries", []):
            name = entry.get("entry")
            if name in grouped and not per_seed:
                group = groups_by_member[name]
                if group["label"] not in emitted_groups:
                    emitted_groups.add(group["label"])
                    rows.append((group["label"], group.get("algo") or "", group.get("metrics", {}), "iqm", "ci95", scenario))
                continue
            label = entry.get("label") or name
            rows.append((label, entry.get("algo") or "", entry.get("metrics", {}), "mean", "ci95", scenario))
        for label, algo, metrics, centre, ci_key, scen in rows:
            s = series.setdefault(label, Series(label=label, algo=algo, bars={}))
            for metric, summary in metrics.items():
                if not isinstance(summary, Mapping):
                    continue
                ci = summary.get(ci_key) or (None, None)
                s.bars[(scen, metric)] = Bar(summary.get(centre), ci[0], ci[1])
    return list(series.values())


def plot_compare_bars(
    payload: Mapping[str, Any],
    out: Path | str,
    metrics: Sequence[str] | None = None,
    *,
    per_seed: bool = False,
    title: str | None = None,
) -> Path:
    """Draw grouped CI bars of ``metrics`` (default collision and completion rate) into ``out`` (PNG)."""
    require_matplotlib()
    import matplotlib.pyplot as plt

    metrics = list(metrics or DEFAULT_METRICS)
    scenarios = list(scenario_payloads(payload))
    series = plot_series(payload, per_seed=per_seed)
    if not series:
        raise UsageError("the compare result has no entries to plot", "--from", "compare at least one entry")
    known = {metric for s in series for (_, metric) in s.bars}
    missing = [m for m in metrics if m not in known]
    if missing:
        raise UsageError(
            f"metric {', '.join(missing)} is not in the compare result",
            "--metric",
            f"use one of: {', '.join(sorted(known))}",
        )

    colors = colors_for(s.algo for s in series)
    with plt.rc_context(RC_PARAMS):
        first = scenario_payloads(payload)[scenarios[0]]
        if title is None:
            where = scenarios[0] if len(scenarios) == 1 else "per scenario"
            title = f"{where} · {first.get('formation')} · {first.get('episodes')} episodes · error bars: 95% CI"
        if len(scenarios) == 1:
            fig = _single_scenario(plt, series, colors, scenarios[0], metrics, title)
        else:
            fig = _per_scenario(plt, series, colors, scenarios, metrics, title)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format="png")
        plt.close(fig)
    return out


def _values(series: Series, scenario: str, metric: str) -> tuple[float, float, float]:
    """Plotted value and the lower/upper error-bar lengths (display units; NaN value = undefined)."""
    scale = display_scale(metric)
    bar = series.bars.get((scenario, metric), Bar(None, None, None))
    if bar.value is None:
        return float("nan"), 0.0, 0.0
    v = bar.value * scale
    lo = v if bar.lo is None else bar.lo * scale
    hi = v if bar.hi is None else bar.hi * scale
    return v, max(v - lo, 0.0), max(hi - v, 0.0)


def _draw_bars(ax: Any, positions: np.ndarray, values: Sequence[float], err_lo, err_hi, width: float, color, label=None) -> None:
    values = np.asarray(values, dtype=float)
    ax.bar(
        positions,
        np.nan_to_num(values, nan=0.0),
        width,
        yerr=[err_lo, err_hi],
        color=color,
        edgecolor="black",
        linewidth=0.4,
        error_kw={"elinewidth": 0.8, "capsize": 2.0, "ecolor": "black"},
        label=label,
    )
    for position, value in zip(positions, values, strict=True):
        if not np.isfinite(value):
            ax.text(position, 0.0, "n/a", ha="center", va="bottom", fontsize=6, color="grey")


def _finish_axis(ax: Any, metric: str) -> None:
    ax.set_ylabel(metric_label(metric))
    if metric.endswith("_rate"):
        ax.set_ylim(0.0, min(max(ax.get_ylim()[1], 5.0), 105.0))
    ax.grid(axis="x", visible=False)


def _single_scenario(
    plt: Any, series: Sequence[Series], colors: Sequence[str], scenario: str, metrics: Sequence[str], title: str
) -> Any:
    """One panel per metric side by side, one labelled bar per series."""
    width = max(2.6, 0.8 + 0.55 * len(series))
    fig, axes = plt.subplots(1, len(metrics), figsize=(width * len(metrics), 3.0), squeeze=False)
    x = np.arange(len(series), dtype=float)
    long_labels = max(len(s.label) for s in series) > 8
    for ax, metric in zip(axes[0], metrics, strict=True):
        triples = [_values(s, scenario, metric) for s in series]
        _draw_bars(ax, x, [t[0] for t in triples], [t[1] for t in triples], [t[2] for t in triples], 0.7, colors)
        ax.set_xticks(x)
        ax.set_xticklabels([s.label for s in series], rotation=30 if long_labels else 0, ha="right" if long_labels else "center")
        _finish_axis(ax, metric)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _per_scenario(
    plt: Any, series: Sequence[Series], colors: Sequence[str], scenarios: Sequence[str], metrics: Sequence[str], title: str
) -> Any:
    """One panel per metric stacked; bars grouped by scenario, one colour per series, legend on top."""
    width = 0.8 / len(series)
    x = np.arange(len(scenarios), dtype=float)
    panel_width = max(4.0, 1.2 + 0.28 * len(series) * len(scenarios))
    fig, axes = plt.subplots(len(metrics), 1, figsize=(panel_width, 2.5 * len(metrics)), squeeze=False, sharex=True)
    for ax, metric in zip(axes[:, 0], metrics, strict=True):
        for k, (s, color) in enumerate(zip(series, colors, strict=True)):
            triples = [_values(s, scenario, metric) for scenario in scenarios]
            offsets = x - 0.4 + width * (k + 0.5)
            values, err_lo, err_hi = ([t[i] for t in triples] for i in range(3))
            _draw_bars(ax, offsets, values, err_lo, err_hi, width * 0.92, color, s.label)
        _finish_axis(ax, metric)
    bottom = axes[-1, 0]
    bottom.set_xticks(x)
    bottom.set_xticklabels([s.upper() if s[:1] == "s" and s[1:].isdigit() else s for s in scenarios])
    bottom.set_xlabel("scenario")
    fig.tight_layout()
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=min(len(series), 5), frameon=False, title=title
    )
    return fig
