"""`ldectl runs list|show|rm|reindex`: look at and tidy the run registry."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import JsonOption, RegistryOption, emit_json, errors_to_exit, state
from ldectl.store.registry import Registry

RunArgument = Annotated[str, typer.Argument(help="Run id, or the run's unique --name label.")]

# The manifest fields `runs list` shows, in order.
LIST_FIELDS = ("run_id", "name", "algo", "scenario", "formation", "seed", "status", "step", "best_score", "created_at")

runs_app = typer.Typer(help="List, show, remove and reindex training runs.", no_args_is_help=True)


def _registry(root: Path | None, *, must_exist: bool = True) -> Registry:
    registry = Registry(root)
    if must_exist or registry.root.exists():
        registry.open(create=False)
    return registry


@runs_app.command("list")
def list_runs(ctx: typer.Context, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """List every run, oldest first."""
    with errors_to_exit(ctx):
        reg = _registry(registry, must_exist=False)
        manifests = reg.list_runs() if reg.root.exists() else []
    rows = [{key: m.get(key) for key in LIST_FIELDS} for m in manifests]
    if json_output:
        emit_json({"registry": str(reg.root), "runs": rows})
        return
    table = Table(title=f"runs in {reg.root}")
    for key in LIST_FIELDS[:-1]:
        table.add_column(key, no_wrap=key == "run_id")
    for row in rows:
        table.add_row(*(_cell(row[key]) for key in LIST_FIELDS[:-1]))
    state(ctx).out.print(table)


@runs_app.command("show")
def show_run(ctx: typer.Context, run: RunArgument, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """Show a run's manifest, checkpoint files and latest metrics."""
    with errors_to_exit(ctx):
        found = _registry(registry).get(run)
        manifest = found.refresh()
        files = sorted(p.name for p in (found.dir / "checkpoints").glob("step_*.h5"))
        records = found.read_metrics()
    last_eval = next((r for r in reversed(records) if r.get("kind") == "eval"), None)
    if json_output:
        emit_json({"run_id": found.id, "path": str(found.dir), "manifest": manifest, "checkpoint_files": files,
                   "metrics_records": len(records), "last_eval": last_eval})
        return
    out = state(ctx).out
    table = Table("field", "value", title=f"run {found.id}")
    for key, value in manifest.items():
        if key not in ("evals",):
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
        target = reg.get(run).id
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
