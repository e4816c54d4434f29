"""`ldectl bench train`: frames and updates per second of the whole training loop, and one update's cost.

Registered on the ``bench`` group of :mod:`ldectl.cli.bench`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit, state


def bench_train_command(
    ctx: typer.Context,
    config: Annotated[Path | None, typer.Option("--config", help="Experiment YAML [default: the default experiment].")] = None,
    algo: Annotated[str | None, typer.Option("--algo", help="lde-maddpg, gat-maddpg, maddpg, qmix, vdn or roma.")] = None,
    frames: Annotated[int, typer.Option("--frames", min=1, help="Timed frames per loop measurement.")] = 6_000,
    updates: Annotated[int, typer.Option("--updates", min=1, help="Updates per --per-frames frames (second figure).")] = 100,
    per_frames: Annotated[int, typer.Option("--per-frames", min=1, help="Frames per --updates updates.")] = 6_000,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed single updates.")] = 10,
    device: Annotated[str | None, typer.Option("--device", help="auto, cpu or cuda [default: the spec's].")] = None,
    json_output: JsonOption = False,
) -> None:
    """Time the training loop at the spec's update ratio and at --updates/--per-frames, and one update."""
    from ldectl.specs.resolve import TrainOverrides, resolve_experiment
    from ldectl.training.bench import bench_train

    with errors_to_exit(ctx):
        spec = resolve_experiment(config, TrainOverrides(algo=algo))
        figures = bench_train(spec, frames=frames, updates=updates, per_frames=per_frames, update_repeats=repeats, device=device)
    if json_output:
        emit_json(figures)
        return
    state(ctx).out.print(_table(figures))


def _table(f: dict[str, Any]) -> Table:
    title = (f"training loop: {f['algo']} on {f['scenario']} / {f['formation']}, B={f['num_envs']}, N={f['num_agents']}, "
             f"batch {f['batch_size']}, {f['device']}, {f['threads']} threads")
    table = Table("measurement", "updates/frame", "frames/s", "updates/s", title=title)
    for label, key in (("spec's ratio", "default_ratio"), ("given ratio", "given_ratio")):
        row = f[key]
        table.add_row(label, f"{row['updates_per_frame']:.4g}", f"{row['frames_per_s']:,.0f}", f"{row['updates_per_s']:,.2f}")
    u = f["update"]
    table.add_row(f"one update (batch {u['batch_size']}, N={u['num_agents']})", "-", "-", f"{1000.0 / u['update_ms']:,.2f}")
    return table


def register(bench_app: typer.Typer) -> None:
    bench_app.command("train")(bench_train_command)
