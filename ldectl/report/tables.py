"""Rich tables of compare payloads (no plotting dependency).

Rates are shown in percent, other metrics in their own unit (the key's
suffix). Seed groups show their IQM over seeds and the CI over seeds;
entries show mean ± std over episodes and the CI over episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rich.table import Table

from ldectl.evaluation.compare.payload import metric_order

_UNITS = {"_rate": "%", "_s": "s", "_kj": "kJ", "_m": "m"}


def metric_unit(metric: str) -> str:
    for suffix, unit in _UNITS.items():
        if metric.endswith(suffix):
            return unit
    return ""


def _scale(metric: str) -> float:
    return 100.0 if metric.endswith("_rate") else 1.0


def _num(value: float | None, metric: str, digits: int = 2) -> str:
    if value is None:
        return "–"
    v = value * _scale(metric)
    return f"{v:.1f}" if metric.endswith("_rate") else f"{v:.{digits}f}"


def _ci(ci: Sequence[float] | None, metric: str) -> str:
    if not ci:
        return ""
    return f"[{_num(ci[0], metric)}, {_num(ci[1], metric)}]"


def format_summary(summary: Mapping[str, Any] | None, metric: str, episodes: int | None = None) -> str:
    """``mean ± std`` over a second line with the 95 % CI, or ``–`` when undefined.

    When the metric is defined in fewer than ``episodes`` episodes (flight time
    only counts successful ones), a third line says in how many.
    """
    if not summary or summary.get("mean") is None:
        return "–" if episodes is None else f"–\n(n = 0 of {episodes})"
    text = f"{_num(summary['mean'], metric)} ± {_num(summary.get('std'), metric)}\n{_ci(summary.get('ci95'), metric)}"
    if episodes is not None and summary.get("n") is not None and summary["n"] != episodes:
        text += f"\n(n = {summary['n']} of {episodes})"
    return text


def format_group(summary: Mapping[str, Any] | None, metric: str) -> str:
    if not summary or summary.get("iqm") is None:
        return "–"
    return f"IQM {_num(summary['iqm'], metric)}\n{_ci(summary.get('ci95'), metric)}"


def _metric_cell(metric: str) -> str:
    unit = metric_unit(metric)
    return f"{metric} ({unit})" if unit else metric


def _columns(payload: Mapping[str, Any], per_seed: bool) -> list[tuple[str, Mapping[str, Any], bool]]:
    """``(header, metrics, is_group)`` per column: groups in place of their members unless ``per_seed``."""
    groups = payload.get("groups") or []
    member_of = {m: g for g in groups for m in g.get("members", [])}
    columns: list[tuple[str, Mapping[str, Any], bool]] = []
    shown: set[str] = set()
    for entry in payload.get("entries", []):
        group = member_of.get(entry["entry"])
        if group is not None and group["label"] not in shown:
            shown.add(group["label"])
            columns.append((f"{group['label']}\nIQM over seeds", group.get("metrics", {}), True))
        if group is None or per_seed:
            columns.append((entry.get("label") or entry["entry"], entry.get("metrics", {}), False))
    return columns


def compare_table(payload: Mapping[str, Any], metrics: Sequence[str] | None = None, per_seed: bool = False) -> Table:
    """Metrics as rows, entries (and seed groups) as columns."""
    title = (
        f"{payload.get('scenario')} · {payload.get('formation')} · {payload.get('episodes')} episodes"
        f" from seed {payload.get('seed')} · mean ± std, 95% CI"
    )
    table = Table(title=title, show_lines=True)
    table.add_column("metric", style="bold")
    columns = _columns(payload, per_seed)
    for header, _, _ in columns:
        table.add_column(header, justify="right")
    keys = metrics or metric_order({k for _, m, _ in columns for k in m})
    episodes = payload.get("episodes")
    for metric in keys:
        cells = [
            format_group(m.get(metric), metric) if is_group else format_summary(m.get(metric), metric, episodes)
            for _, m, is_group in columns
        ]
        table.add_row(_metric_cell(metric), *cells)
    return table


def paired_table(payload: Mapping[str, Any], metrics: Sequence[str] | None = None) -> Table | None:
    """Entry − baseline per metric: mean difference, paired CI, probability of improvement."""
    paired = payload.get("paired")
    if not paired:
        return None
    labels = {e["entry"]: e.get("label") or e["entry"] for e in payload.get("entries", [])}
    baseline = payload.get("baseline")
    table = Table(title=f"paired against {labels.get(baseline, baseline)} (entry − baseline, same episodes)", show_lines=True)
    table.add_column("metric", style="bold")
    for ref in paired:
        table.add_column(labels.get(ref, ref), justify="right")
    keys = metrics or metric_order({k for diffs in paired.values() for k in diffs})
    for metric in keys:
        cells = []
        for diffs in paired.values():
            d = diffs.get(metric)
            if not d or d.get("mean_diff") is None:
                cells.append("–")
                continue
            sign = "+" if d["mean_diff"] * _scale(metric) >= 0 else ""
            cells.append(
                f"{sign}{_num(d['mean_diff'], metric)} {_ci(d.get('ci95'), metric)}\nP(better) {d['prob_improvement']:.2f}"
            )
        table.add_row(_metric_cell(metric), *cells)
    return table


def scenarios_table(payload: Mapping[str, Any], metric: str, per_seed: bool = False) -> Table:
    """One metric, entries as rows and scenarios as columns (the paper's per-scenario layout)."""
    scenarios = payload["scenarios"]
    table = Table(title=f"{_metric_cell(metric)} per scenario · {payload.get('formation')} · {payload.get('episodes')} episodes")
    table.add_column("entry", style="bold", no_wrap=True)
    for name in scenarios:
        table.add_column(name, justify="right")
    rows: dict[str, list[str]] = {}
    for index, single in enumerate(scenarios.values()):
        for header, metrics, is_group in _columns(single, per_seed):
            summary = metrics.get(metric)
            key = "iqm" if is_group else "mean"
            value = None if not summary else summary.get(key)
            rows.setdefault(header.split("\n")[0], ["–"] * len(scenarios))[index] = _num(value, metric)
    for label, cells in rows.items():
        table.add_row(label, *cells)
    _add_paired_rows(table, scenarios, metric)
    return table


def _add_paired_rows(table: Table, scenarios: Mapping[str, Any], metric: str) -> None:
    """Per entry, the paired difference to the baseline and P(better) in every scenario."""
    first = next(iter(scenarios.values()))
    baseline = first.get("baseline")
    if not first.get("paired"):
        return
    labels = {e["entry"]: e.get("label") or e["entry"] for e in first.get("entries", [])}
    for ref in first["paired"]:
        cells = []
        for single in scenarios.values():
            d = (single.get("paired") or {}).get(ref, {}).get(metric)
            if not d or d.get("mean_diff") is None:
                cells.append("–")
                continue
            sign = "+" if d["mean_diff"] >= 0 else ""
            cells.append(f"{sign}{_num(d['mean_diff'], metric)}\n{d['prob_improvement']:.2f}")
        table.add_row(f"Δ {labels.get(ref, ref)}\nP(better)", *cells, style="italic")
    table.caption = (
        f"Δ: entry − {labels.get(baseline, baseline)} over the same episodes; "
        "P(better): share of episodes where the entry does better (ties count half)"
    )


def render_compare(
    console: Any, payload: Mapping[str, Any], metrics: Sequence[str] | None = None, per_seed: bool = False
) -> None:
    """Print a compare payload: per-scenario tables for all-paper, else the metric and paired tables."""
    if "scenarios" in payload:
        for metric in metrics or ("collision_rate", "completion_rate"):
            console.print(scenarios_table(payload, metric, per_seed=per_seed))
        return
    console.print(compare_table(payload, metrics, per_seed=per_seed))
    paired = paired_table(payload, metrics)
    if paired is not None:
        console.print(paired)
    reused = [e.get("label") or e["entry"] for e in payload.get("entries", []) if e.get("reused")]
    if reused:
        console.print(f"reused stored evaluations of: {', '.join(reused)}")
