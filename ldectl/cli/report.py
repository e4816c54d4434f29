"""`ldectl report SWEEP.yaml --out DIR`: the sweep's figures and tables, from what the registry holds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ldectl.cli.common import JsonOption, QuietOption, emit_json, errors_to_exit, state
from ldectl.cli.runs import RegistryOption


def report_command(
    ctx: typer.Context,
    path: Annotated[Path, typer.Argument(metavar="SWEEP.yaml", help="The sweep whose runs to report on.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for report.md, report.html, report.json and the PNG figures.",
                                      show_default=False)],
    registry: RegistryOption = None,
    device: Annotated[str, typer.Option("--device", help="Where the reference controllers fly: auto, cpu or cuda.")] = "auto",
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Learning curves, per-scenario bars, the random-scenario table, the reward ablation and swarm-size
    generalisation, with the paper's numbers beside ours (needs the `plot` extra)."""
    from ldectl.report import require_matplotlib
    from ldectl.report.sweep_report import write_report
    from ldectl.sweep.results import gather_report

    app_state = state(ctx)
    say = None if json_output or quiet else (lambda line: app_state.err.print(line, highlight=False))
    with errors_to_exit(ctx):
        require_matplotlib()
        payload = gather_report(path, registry=registry, device=device, progress=say)
        written = write_report(payload, out)
    if json_output:
        emit_json({**written, "report": payload})
        return
    for name in written["files"]:
        app_state.out.print(f"wrote {out / name}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("report")(report_command)
