"""The swarm-size report's table and figure (``compare --formation F --formation G ...``, docs/swarm-sizes.md).

The table has one row per formation (N ascending) and, per entry, its mean
completion, collision and timeout rates and flight time; the figure draws each
of those four metrics against N, one line per entry with 95% CI bars.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rich.table import Table

from ldectl.evaluation.compare.sizes import SIZE_METRICS, size_rows
from ldectl.report import require_matplotlib
from ldectl.report.style import RC_PARAMS, colors_for, display_scale, metric_label


def _cell(summary: Mapping[str, Any] | None, metric: str) -> str:
    mean = None if summary is None else summary.get("mean")
    if mean is None:
        return "—"
    scale = display_scale(metric)
    return f"{mean * scale:.1f}" if scale != 1.0 else f"{mean:.2f}"


def sizes_table(payload: Mapping[str, Any]) -> Table:
    """One row per (entry, formation), formations in N order: completion, collision, timeout and flight time."""
    title = f"{payload.get('scenario')} · {payload.get('episodes')} episodes · seed {payload.get('seed')} · means"
    table = Table(title=title)
    for name in ("entry", "formation", "N"):
        table.add_column(name, justify="right" if name == "N" else "left")
    for metric in SIZE_METRICS:
        table.add_column(metric_label(metric), justify="right")
    previous = None
    for row in size_rows(dict(payload)):
        label = row["label"] if row["label"] != previous else ""
        previous = row["label"]
        table.add_row(label, row["formation"], str(row["num_agents"]), *[_cell(row.get(m), m) for m in SIZE_METRICS])
    return table


def plot_sizes(payload: Mapping[str, Any], out: Path | str) -> Path:
    """Draw :data:`SIZE_METRICS` against N into ``out`` (PNG): one panel per metric, one line per entry.

    The x axis has one tick per formation in N order (labelled with its name and N), so two formations of the
    same size (grid-40 and circle-40) stand side by side instead of on one vertical line.
    """
    require_matplotlib()
    import matplotlib.pyplot as plt

    rows = size_rows(dict(payload))
    sizes = list(payload["sizes"])
    position = {size["formation"]: k for k, size in enumerate(sizes)}
    labels = list(dict.fromkeys(r["label"] for r in rows))
    algos = [next(r["algo"] for r in rows if r["label"] == label) for label in labels]
    colors = colors_for(algos)
    with plt.rc_context(RC_PARAMS):
        width = max(4.0, 0.7 * len(sizes))
        fig, axes = plt.subplots(1, len(SIZE_METRICS), figsize=(width * len(SIZE_METRICS), 3.9), squeeze=False)
        for ax, metric in zip(axes[0], SIZE_METRICS, strict=True):
            scale = display_scale(metric)
            for label, color in zip(labels, colors, strict=True):
                mine = [r for r in rows if r["label"] == label and r.get(metric) and r[metric].get("mean") is not None]
                if not mine:
                    continue
                x = [position[r["formation"]] for r in mine]
                mean = [r[metric]["mean"] * scale for r in mine]
                ci = [r[metric].get("ci95") or [r[metric]["mean"], r[metric]["mean"]] for r in mine]
                lo = [m - c[0] * scale for m, c in zip(mean, ci, strict=True)]
                hi = [c[1] * scale - m for m, c in zip(mean, ci, strict=True)]
                ax.errorbar(x, mean, yerr=[lo, hi], marker="o", capsize=3, color=color, label=label)
            ax.set_title(metric_label(metric))
            ax.set_xticks(range(len(sizes)))
            ax.set_xticklabels([f"{s['formation']}\nN={s['num_agents']}" for s in sizes], fontsize=7)
            ax.set_xlim(-0.5, len(sizes) - 0.5)
        axes[0][0].legend(loc="best")
        fig.suptitle(f"{payload.get('scenario')} · {payload.get('episodes')} episodes per formation · "
                     "error bars: 95% CI · flight time over successful episodes only")
        fig.tight_layout()
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format="png")
        plt.close(fig)
    return out
