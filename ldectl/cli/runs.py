"""`ldectl runs list|show|rm|reindex`: look at and tidy the run registry.

A registry folder that does not exist is "not found" (exit 5) for every
command, as for ``eval RUN`` and ``train --resume``. ``runs list`` lists the
run folders it cannot read (no manifest, a damaged one) under ``damaged``,
so one bad folder never hides the others; ``runs rm`` removes them by id.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit, state

RegistryOption = Annotated[
    Path | None,
    typer.Option("--registry", help="Registry folder (default: $LDECTL_REGISTRY, else ./registry).", show_default=False),
]
RunArgument = Annotated[str, typer.Argument(help="Run id, or the run's unique --name label.")]

# The manifest fields `runs list` shows, in order.
LIST_FIELDS = ("run_id", "name", "algo", "scenario", "formation", "seed", "status", "step", "best_score", "created_at")

runs_app = typer.Typer(help="List, show, remove and reindex training runs.", no_args_is_help=True)


def _registry(root: Path | None):  # type: ignore[no-untyped-def]
    from ldectl.store.registry import Registry

    return Registry(root).open(create=False)


@runs_app.command("list")
def list_runs(ctx: typer.Context, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """List every run, oldest first, and the run folders that cannot be read."""
    from ldectl.store.recovery import damaged_runs

    with errors_to_exit(ctx):
        reg = _registry(registry)
        manifests = reg.list_runs()
        damaged = damaged_runs(reg, manifests)
    rows = [{key: m.get(key) for key in LIST_FIELDS} for m in manifests]
    if json_output:
        emit_json({"registry": str(reg.root), "runs": rows, "damaged": damaged})
        return
    table = Table(title=f"runs in {reg.root}")
    for key in LIST_FIELDS[:-1]:
        table.add_column(key, no_wrap=key == "run_id")
    for row in rows:
        table.add_row(*(_cell(row[key]) for key in LIST_FIELDS[:-1]))
    for entry in damaged:
        table.add_row(entry["run_id"], *["-"] * (LIST_FIELDS.index("status") - 1), "damaged",
                      *["-"] * (len(LIST_FIELDS) - 2 - LIST_FIELDS.index("status")))
    state(ctx).out.print(table)
    for entry in damaged:  # plain lines: one per folder, however narrow the terminal
        sys.stderr.write(f"damaged run {entry['run_id']}: {entry['error']}\n")


@runs_app.command("show")
def show_run(ctx: typer.Context, run: RunArgument, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """Show a run's manifest, checkpoint files and latest metrics."""
    with errors_to_exit(ctx):
        found = _registry(registry).get(run)
        manifest = found.refresh()
        status = found.status()
        files = [f"step_{step}.h5" for step in found.checkpoint_steps()]
        records = found.read_metrics()
    last_eval = next((r for r in reversed(records) if r.get("kind") == "eval"), None)
    if json_output:
        emit_json({"run_id": found.id, "path": str(found.dir), "status": status, "manifest": manifest,
                   "checkpoint_files": files, "metrics_records": len(records), "last_eval": last_eval})
        return
    out = state(ctx).out
    table = Table("field", "value", title=f"run {found.id}")
    for key, value in manifest.items():
        if key == "status" and value != status:
            table.add_row(key, f"{status} (the manifest says {value}; its writer is gone)")
        elif key not in ("evals",):
            table.add_row(key, _cell(value))
    table.add_row("evals", str(len(manifest.get("evals") or [])))
    table.add_row("checkpoint files", ", ".join(files) or "-")
    table.add_row("metrics records", str(len(records)))
    out.print(table)


@runs_app.command("rm")
def remove_run(
    ctx: typer.Context,
    run: RunArgument,
    registry: RegistryOption = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation on a terminal.")] = False,
    json_output: JsonOption = False,
) -> None:
    """Delete a run's folder (asks first on a terminal unless --yes)."""
    with errors_to_exit(ctx):
        reg = _registry(registry)
        target = reg.resolve_id(run)
        if not (yes or json_output) and sys.stdin.isatty() and not typer.confirm(f"Delete run {target}?"):
            raise typer.Exit(0)
        removed = reg.remove(target)
    if json_output:
        emit_json({"removed": removed})
    else:
        state(ctx).out.print(f"removed {removed}")


@runs_app.command("reindex")
def reindex(ctx: typer.Context, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """Rebuild index.sqlite from the run manifests."""
    with errors_to_exit(ctx):
        reg = _registry(registry)
        count = reg.reindex()
    if json_output:
        emit_json({"registry": str(reg.root), "runs": count})
    else:
        state(ctx).out.print(f"indexed {count} run{'s' if count != 1 else ''} in {reg.root}")


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_cell(v)}" for k, v in value.items())
    return str(value)


def register(app: typer.Typer) -> None:
    app.add_typer(runs_app, name="runs")
