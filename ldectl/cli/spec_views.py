"""Text renderings of spec summaries, shared by the `formations` and `scenarios` command groups.

They take the dicts of :mod:`ldectl.specs.describe` (the same payloads as the
``--json`` output) and print rich tables; user text is never read as markup.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from ldectl.specs.describe import PAPER_SPEED_LIMIT
from ldectl.specs.loading import dump_yaml

PlotOption = Annotated[
    Path | None,
    typer.Option(
        "--plot",
        metavar="FILE.png",
        dir_okay=False,
        show_default=False,
        help="Also draw top and side views to this PNG file (needs the plot extra: pip install 'ldectl[plot]').",
    ),
]


def cell(value: Any) -> Text:
    """A table cell: numbers trimmed, vectors bracketed, None as a dash, never markup."""
    if value is None:
        return Text("-")
    if isinstance(value, bool):
        return Text("yes" if value else "no")
    if isinstance(value, float):
        return Text(f"{value:.4g}")
    if isinstance(value, (list, tuple)):
        return Text("[" + ", ".join(str(cell(v)) for v in value) + "]")
    return Text(str(value))


def table(rows: Iterable[dict[str, Any]], columns: Sequence[str]) -> Table:
    out = Table(*columns)
    for row in rows:
        out.add_row(*(cell(row.get(c)) for c in columns))
    return out


def print_header(console: Console, summary: dict[str, Any]) -> None:
    description = summary["spec"].get("description")
    title = f"{summary['name']} ({summary['kind']})" + (f": {description}" if description else "")
    console.print(Text(title, style="bold"), soft_wrap=True)


def print_resolved(console: Console, spec: dict[str, Any]) -> None:
    """Every field of the spec with its defaults filled in, as YAML."""
    console.print(Text("\nResolved spec (defaults filled in):", style="bold"))
    console.print(Text(dump_yaml(spec).rstrip()), soft_wrap=True)


def print_formation(console: Console, summary: dict[str, Any]) -> None:
    print_header(console, summary)
    closest = summary["min_slot_distance_m"]
    gap = "a single slot" if closest is None else f"closest slots {closest:.4g} m apart"
    console.print(Text(f"{summary['count']} slots, spacing {summary['spacing']:.4g} m, {gap}"), soft_wrap=True)
    rows = [{"slot": k, "x": x, "y": y, "z": z} for k, (x, y, z) in enumerate(summary["slots"])]
    console.print(Text("\nSlot offsets from the formation centre (m):", style="bold"))
    console.print(table(rows, ("slot", "x", "y", "z")))
    print_resolved(console, summary["spec"])


def print_scenario(console: Console, summary: dict[str, Any]) -> None:
    print_header(console, summary)
    spec = summary["spec"]
    airspace = spec["airspace"]
    console.print(
        Text(
            f"airspace {cell(airspace['low'])}-{cell(airspace['high'])} m, goal {cell(spec['goal'])} m, "
            f"spawn origin {cell(spec['spawn']['origin'])} m, dt {spec['episode']['dt']} s, t_max {spec['episode']['t_max']} s"
        ),
        soft_wrap=True,
    )
    if "generator" in summary:
        rows = [{"parameter": k, "value": v} for k, v in summary["generator"].items()]
        console.print(Text("\nRandom obstacle generator:", style="bold"))
        console.print(table(rows, ("parameter", "value")))
    elif summary["obstacles"]:
        rows = [{"#": k, **ob, "note": _speed_note(ob["peak_speed_m_s"])} for k, ob in enumerate(summary["obstacles"])]
        console.print(Text("\nObstacles (peak speed in m/s):", style="bold"))
        console.print(table(rows, ("#", "position", "radius", "motion", "peak_speed_m_s", "note")))
    else:
        console.print(Text("no obstacles"))
    print_resolved(console, spec)


def _speed_note(speed: float | None) -> str:
    if speed is None:
        return "not finite"
    return f"above the paper's {PAPER_SPEED_LIMIT} m/s" if speed > PAPER_SPEED_LIMIT else ""
