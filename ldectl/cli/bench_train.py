"""`ldectl bench train`: frames and updates per second of the whole training loop, and one update's cost.

Registered on the ``bench`` group of :mod:`ldectl.cli.bench`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import AlgoOption, JsonOption, SpecDeviceOption, ThreadsOption, emit_json, errors_to_exit, state

SGEMM = (4608, 256, 256)  # shown in the caption; the measurement's own constant is ldectl.training.bench.SGEMM_SHAPE


def bench_train_command(
    ctx: typer.Context,
    config: Annotated[Path | None, typer.Option("--config", help="Experiment YAML (default: the default experiment).")] = None,
    algo: AlgoOption = None,
    frames: Annotated[int, typer.Option("--frames", min=1, help="Timed frames per loop measurement.")] = 6_000,
    updates: Annotated[int, typer.Option("--updates", min=1, help="Updates per --per-frames frames (second figure).")] = 100,
    per_frames: Annotated[int, typer.Option("--per-frames", min=1, help="Frames per --updates updates.")] = 6_000,
    repeats: Annotated[
        int | None,
        typer.Option("--repeats", min=1, show_default=False,
                     help="Timed single updates; on-policy: whole rollout updates (default: chosen by the loop)."),
    ] = None,
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Also time a seed group of this many members (> 1).")] = 1,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Minibatch size [default: the spec's].", show_default=False)
    ] = None,
    device: SpecDeviceOption = None,
    threads: ThreadsOption = None,
    json_output: JsonOption = False,
) -> None:
    """Time the training loop at the spec's update ratio and at --updates/--per-frames, and one update."""
    from ldectl.sim.threads import prepare_process
    from ldectl.specs.resolve import TrainOverrides, resolve_experiment
    from ldectl.training.bench import bench_train

    with errors_to_exit(ctx):
        choice = prepare_process(threads)
        spec = resolve_experiment(config, TrainOverrides(algo=algo))
        if batch_size is not None:
            spec = spec.model_copy(update={"algorithm": spec.algorithm.model_copy(update={"batch_size": batch_size})})
        figures = bench_train(spec, frames=frames, updates=updates, per_frames=per_frames, update_repeats=repeats,
                              seeds=seeds, device=device)
        figures["threads_source"] = choice.source
    if json_output:
        emit_json(figures)
        return
    state(ctx).out.print(_table(figures))


def _table(f: dict[str, Any]) -> Table:
    title = (f"training loop: {f['algo']} on {f['scenario']} / {f['formation']}, B={f['num_envs']}, N={f['num_agents']}, "
             f"batch {f['batch_size']}, {f['device']}, {f['threads']} threads")
    table = Table("measurement", "updates/frame", "frames/s", "frames/s per seed", "updates/s", title=title)
    if f.get("loop") == "on-policy":
        rows = [("loop", f["default_ratio"]), ("rollouts alone", f["collect"])]
    else:
        rows = [("spec's ratio", f["default_ratio"]), ("given ratio", f["given_ratio"])]
        if f.get("seed_group"):
            rows.append((f"{f['seed_group']['seeds']} seeds, spec's ratio", f["seed_group"]))
    for label, row in rows:
        per_seed = row.get("per_seed_frames_per_s")
        table.add_row(label, f"{row['updates_per_frame']:.4g}", f"{row['frames_per_s']:,.0f}",
                      "-" if per_seed is None else f"{per_seed:,.0f}", f"{row['updates_per_s']:,.2f}")
    u = f["update"]
    if f.get("loop") == "on-policy":
        table.add_row(f"one rollout's update ({u['gradient_steps']} steps of {u['batch_size']} env steps, N={u['num_agents']})",
                      "-", "-", "-", f"{1000.0 * u['gradient_steps'] / u['update_ms']:,.2f}")
        table.caption = f"threads from {f.get('threads_source', '-')}"
        return table
    table.add_row(f"one update (batch {u['batch_size']}, N={u['num_agents']}): {u['fastest_update_ms']:.1f} ms", "-", "-",
                  "-", f"{1000.0 / u['update_ms']:,.2f}")
    split = ", ".join(f"{part} {ms:.1f}" for part, ms in u["split_ms"].items()) or "-"
    table.caption = (f"update parts (ms): {split}; matmuls {u['matmul_gflop']:.2f} GFLOP at "
                     f"{u['matmul_gflop_per_s']:.0f} GFLOP/s (a {'×'.join(map(str, SGEMM))} sgemm: "
                     f"{u['sgemm_gflop_per_s']:.0f} GFLOP/s); threads from {f.get('threads_source', '-')}")
    return table


def register(bench_app: typer.Typer) -> None:
    bench_app.command("train")(bench_train_command)
