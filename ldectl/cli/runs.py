"""`ldectl runs list|show|rm|reindex|du|gc`: look at and tidy the run registry.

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

from ldectl.cli.common import JsonOption, RegistryOption, emit_json, errors_to_exit, state
from ldectl.store.registry import Registry

RunArgument = Annotated[str, typer.Argument(help="Run id, or the run's unique --name label.")]

# The manifest fields `runs list` shows, in order.
LIST_FIELDS = ("run_id", "name", "algo", "scenario", "formation", "seed", "status", "step", "best_score", "created_at")

runs_app = typer.Typer(help="List, show, remove and reindex training runs; measure and collect their disk use.",
                       no_args_is_help=True)


def _registry(root: Path | None) -> Registry:
    return Registry(root).open(create=False)


@runs_app.command("list")
def list_runs(ctx: typer.Context, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """List every run, oldest first, with its disk use, and the run folders that cannot be read."""
    from ldectl.store.footprint import run_usage
    from ldectl.store.recovery import damaged_runs

    with errors_to_exit(ctx):
        reg = _registry(registry)
        manifests = reg.list_runs()
        damaged = damaged_runs(reg, manifests)
        sizes = [run_usage(reg.runs_dir / m["run_id"])["total"] for m in manifests]
    rows = [{**{key: m.get(key) for key in LIST_FIELDS}, "size_bytes": size} for m, size in zip(manifests, sizes, strict=True)]
    if json_output:
        emit_json({"registry": str(reg.root), "runs": rows, "damaged": damaged})
        return
    table = Table(title=f"runs in {reg.root}")
    for key in LIST_FIELDS[:-1]:
        table.add_column(key, no_wrap=key == "run_id")
    table.add_column("size", justify="right")
    for row in rows:
        table.add_row(*(_cell(row[key]) for key in LIST_FIELDS[:-1]), human_bytes(row["size_bytes"]))
    for entry in damaged:
        table.add_row(entry["run_id"], *["-"] * (LIST_FIELDS.index("status") - 1), "damaged",
                      *["-"] * (len(LIST_FIELDS) - 2 - LIST_FIELDS.index("status")), "-")
    state(ctx).out.print(table)
    for entry in damaged:  # plain lines: one per folder, however narrow the terminal
        sys.stderr.write(f"damaged run {entry['run_id']}: {entry['error']}\n")


@runs_app.command("show")
def show_run(ctx: typer.Context, run: RunArgument, registry: RegistryOption = None, json_output: JsonOption = False) -> None:
    """Show a run's manifest, checkpoint files and latest metrics."""
    from ldectl.store.metrics_log import effective_records

    with errors_to_exit(ctx):
        found = _registry(registry).get(run)
        manifest = found.refresh()
        status = found.status()
        files = [f"step_{step}.h5" for step in found.checkpoint_steps()]
        records = effective_records(found.read_metrics())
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
    """Rebuild index.sqlite from the run manifests, and each stale metrics.h5 from its metrics.jsonl."""
    from ldectl.store.metrics_h5 import reindex as reindex_registry

    with errors_to_exit(ctx):
        reg = _registry(registry)
        result = reindex_registry(reg)
    count, rebuilt = result["runs"], result["metrics_rebuilt"]
    if json_output:
        emit_json({"registry": str(reg.root), "runs": count, "metrics_rebuilt": rebuilt})
    else:
        state(ctx).out.print(f"indexed {count} run{'s' if count != 1 else ''} in {reg.root}; "
                             f"rebuilt metrics.h5 of {len(rebuilt)}")


@runs_app.command("du")
def disk_use(
    ctx: typer.Context,
    runs: Annotated[list[str] | None, typer.Argument(metavar="[RUN]...", help="Runs to measure (default: all).",
                                                     show_default=False)] = None,
    registry: RegistryOption = None,
    json_output: JsonOption = False,
) -> None:
    """Disk use of each run by part (replay, checkpoints, evals, metrics, other) and of the registry."""
    from ldectl.store.footprint import PARTS, registry_usage

    with errors_to_exit(ctx):
        reg = _registry(registry)
        usage = registry_usage(reg, runs or ())
    if json_output:
        emit_json({"registry": str(reg.root), **usage})
        return
    table = Table(title=f"disk use of {reg.root}")
    table.add_column("run_id", no_wrap=True)
    table.add_column("status")
    for part in (*PARTS, "total"):
        table.add_column(part, justify="right")
    for row in usage["runs"]:
        table.add_row(row["run_id"], _cell(row["status"]), *(human_bytes(row["bytes"][p]) for p in (*PARTS, "total")))
    table.add_row("all runs", "", *(human_bytes(usage["runs_total"][p]) for p in (*PARTS, "total")), end_section=True)
    out = state(ctx).out
    out.print(table)
    out.print(f"registry folder: {human_bytes(usage['registry_bytes'])}")


@runs_app.command("gc")
def collect(
    ctx: typer.Context,
    registry: RegistryOption = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List what would be removed; remove nothing.")] = False,
    keep_checkpoints: Annotated[
        int | None,
        typer.Option("--keep-checkpoints", min=1, help="Newest checkpoints kept besides best (default: each run's "
                     "training.keep_checkpoints).", show_default=False),
    ] = None,
    kept_replay: Annotated[bool, typer.Option("--kept-replay", help="Also drop the replay of finished runs whose spec "
                                              "sets training.keep_replay.")] = False,
    json_output: JsonOption = False,
) -> None:
    """Remove the replay of finished runs, checkpoints beyond keep_checkpoints and best, and crash leftovers.

    Runs being trained are never touched. Without --dry-run, only files a
    --dry-run lists are removed (and only while still safe to remove).
    """
    from ldectl.store.footprint import collect_garbage

    with errors_to_exit(ctx):
        reg = _registry(registry)
        result = collect_garbage(reg, dry_run=dry_run, keep_checkpoints=keep_checkpoints, kept_replay=kept_replay)
    if json_output:
        emit_json({"registry": str(reg.root), "dry_run": dry_run, **result.to_json()})
        return
    out = state(ctx).out
    verb = "would remove" if dry_run else "removed"
    table = Table("run_id", "path", "kind", "size", "reason", title=f"{verb} in {reg.root}")
    for r in result.removals:
        table.add_row(r.run_id, r.path, r.kind, human_bytes(r.bytes), r.reason)
    if result.removals:
        out.print(table)
    for skipped in result.skipped:
        state(ctx).err.print(f"skipped {skipped['run_id']}: {skipped['reason']}")
    out.print(f"{verb} {len(result.removals)} file{'s' if len(result.removals) != 1 else ''}, {human_bytes(result.bytes)}")


def human_bytes(count: int) -> str:
    """A byte count in decimal units (B, kB, MB, GB, TB)."""
    value = float(count)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000:
            return f"{count} B" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    return f"{value:.1f} TB"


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
