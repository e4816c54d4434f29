"""`ldectl sweep run|status SWEEP.yaml`: run a grid of experiments locally or on SLURM, and see where it stands."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import JsonOption, QuietOption, emit_json, errors_to_exit, fail, state
from ldectl.cli.exit_codes import ExitCode
from ldectl.cli.runs import RegistryOption

sweep_app = typer.Typer(help="Run a sweep (a grid of experiments from one file) and see its state.", no_args_is_help=True)

SweepArgument = Annotated[Path, typer.Argument(metavar="SWEEP.yaml", help="The sweep file (`ldectl spec schema sweep`).")]
LogsOption = Annotated[
    Path | None,
    typer.Option("--logs", help="submitit's folder for SLURM job files and logs (default: slurm-logs/SWEEP beside the "
                 "registry).", show_default=False),
]


@contextmanager
def _stop_flag() -> Iterator[list[int]]:
    """SIGINT/SIGTERM become a stop request: running jobs checkpoint, no new one starts."""
    received: list[int] = []
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        received.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@sweep_app.command("run")
def run(
    ctx: typer.Context,
    path: SweepArgument,
    executor: Annotated[str, typer.Option("--executor", help="local (processes on this machine) or slurm (a job array).")] = "local",
    jobs: Annotated[int | None, typer.Option("--jobs", min=1, help="Local jobs at once (default: the cores / the "
                                             "sweep's resources.cpus).", show_default=False)] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the cells, what would run, and the SLURM job script.")] = False,
    wait: Annotated[bool, typer.Option("--wait", help="With slurm: block until the submitted jobs have left the queue.")] = False,
    registry: RegistryOption = None,
    logs: LogsOption = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Train and evaluate every cell not finished yet: start pending ones, resume interrupted ones, skip the rest."""
    from ldectl.sweep.runner import run_sweep

    app_state = state(ctx)
    say = None if json_output or quiet else (lambda line: app_state.err.print(line, highlight=False))
    with errors_to_exit(ctx), _stop_flag() as received:
        payload = run_sweep(path, executor=executor, parallel=jobs, dry_run=dry_run, registry=registry, logs=logs, wait=wait,
                            stop_requested=lambda: bool(received), on_event=say)
    if json_output:
        emit_json(payload)
    elif not quiet:
        _render_run(app_state, payload)
    if received and executor == "slurm":
        raise fail(f"stopped waiting: the submitted jobs stay in the SLURM queue: follow them with `ldectl sweep status "
                   f"{path}`", ExitCode.INTERRUPTED)
    if received:
        raise fail(f"interrupted: running cells were checkpointed: run `ldectl sweep run {path}` again to continue",
                   ExitCode.INTERRUPTED)
    # Cells that did not finish: failed ones raised (exit 1, as any unexpected error); interrupted ones lost their
    # worker (a kill, a crash of the machine) and continue exactly when the sweep is run again (exit 130).
    final = payload.get("final", [])
    failed = [c for c in final if c["state"] == "failed"]
    interrupted = [c for c in final if c["state"] in ("interrupted", "pending")]
    if failed:
        first = failed[0]
        raise fail(f"{len(failed)} of {len(final)} cells failed: {first['label']}: {first['error']}: see `ldectl sweep "
                   f"status {path}`; run the sweep again to retry them", ExitCode.UNEXPECTED)
    if interrupted:
        raise fail(f"{len(interrupted)} of {len(final)} cells were interrupted ({interrupted[0]['label']} first): "
                   f"run `ldectl sweep run {path}` again to continue them", ExitCode.INTERRUPTED)


@sweep_app.command("status")
def status(
    ctx: typer.Context,
    path: SweepArgument,
    registry: RegistryOption = None,
    logs: LogsOption = None,
    json_output: JsonOption = False,
) -> None:
    """A table of the sweep's cells by state: pending, queued, running, interrupted, failed (with the error), finished."""
    from ldectl.sweep.runner import sweep_status

    with errors_to_exit(ctx):
        payload = sweep_status(path, registry=registry, logs=logs)
    if json_output:
        emit_json(payload)
        return
    out = state(ctx).out
    order = {name: i for i, name in enumerate(payload["counts"])}
    by_state = sorted(payload["cells"], key=lambda c: order[c["state"]])  # stable: file order within a state
    out.print(_cells_table(by_state, f"sweep {payload['sweep']} in {payload['registry']}"))
    out.print("  ".join(f"{name} {n}" for name, n in payload["counts"].items()))


def _render_run(app_state: Any, payload: dict[str, Any]) -> None:
    out = app_state.out
    if payload["dry_run"]:
        table = _cells_table(payload["cells"], f"sweep {payload['sweep']}: {len(payload['jobs'])} jobs to run", action=True)
        out.print(table)
        if "script" in payload:
            typer.echo(payload["script"])
        return
    if payload["executor"] == "slurm":
        for label, job in payload.get("slurm_jobs", {}).items():
            out.print(f"submitted {label} as SLURM job {job}", highlight=False)
        if not payload.get("slurm_jobs"):
            out.print("nothing to submit: every cell is finished, running or queued")
    if "final" in payload:
        out.print(_cells_table(payload["final"], f"sweep {payload['sweep']} after {payload['wall_s']:.0f} s"))
    out.print("  ".join(f"{name} {n}" for name, n in payload["counts"].items()))


def _cells_table(cells: list[dict[str, Any]], title: str, *, action: bool = False) -> Table:
    columns = ["cell", "state", "frames", "evals", "run", "detail"] + (["action"] if action else [])
    table = Table(title=title)
    for column in columns:
        table.add_column(column, overflow="fold")
    for c in cells:
        budget = c["budget"].get("steps") or c["budget"].get("episodes")
        detail = c["error"] or (f"SLURM {c['slurm_job']}" if c.get("slurm_job") else "")
        row = [c["label"], c["state"], f"{c['frames']}/{budget}", f"{c['evals_done']}/{c['evals_planned']}", c["run_id"] or "-",
               detail]
        table.add_row(*row, *([c["action"]] if action else []))
    return table


def register(app: typer.Typer) -> None:
    app.add_typer(sweep_app, name="sweep")
