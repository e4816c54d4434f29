"""`ldectl plot curves|trajectory|bars`: paper-style figures (needs the `plot` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

# The data sources pull in the comparison library (and, to fly, torch): they
# are imported when a command runs, so the CLI starts without them.
from ldectl.cli.common import (
    DeviceOption,
    FormationOption,
    JsonOption,
    RegistryOption,
    ScenarioOption,
    emit_json,
    errors_to_exit,
    state,
)
from ldectl.report import require_matplotlib
from ldectl.report.bars import load_compare_json, plot_compare_bars
from ldectl.report.curves import plot_training_curves
from ldectl.specs.defaults import DEFAULT_DEVICE
from ldectl.store.registry import Registry

plot_app = typer.Typer(
    help="Figures: training curves, flight trajectories, comparison bars (needs matplotlib, the `plot` extra of ldectl).",
    no_args_is_help=True,
)

OutOption = Annotated[Path, typer.Option("--out", help="PNG file to write.", show_default=False)]


def _done(ctx: typer.Context, json_output: bool, written: dict) -> None:
    if json_output:
        emit_json(written)
        return
    for key in ("out", "gif"):
        if key in written:
            state(ctx).out.print(f"wrote {written[key]}")


@plot_app.command("curves")
def curves(
    ctx: typer.Context,
    runs: Annotated[
        list[str],
        typer.Argument(metavar="RUN", help="Run ids or labels; runs differing only by seed share a band.", show_default=False),
    ],
    out: OutOption,
    smooth: Annotated[int, typer.Option("--smooth", min=1, help="Moving-average window over reward records.")] = 1,
    registry: RegistryOption = None,
    json_output: JsonOption = False,
) -> None:
    """Training curves: per-drone and swarm reward per episode, eval completion and collision per frame."""
    with errors_to_exit(ctx):
        require_matplotlib()
        from ldectl.cli.plot_sources import training_curve_lines

        path = plot_training_curves(training_curve_lines(Registry(registry), runs), out, smooth=smooth)
    _done(ctx, json_output, {"out": str(path), "runs": list(runs)})


@plot_app.command("trajectory")
def trajectory(
    ctx: typer.Context,
    entry: Annotated[str, typer.Argument(metavar="RUN|CONTROLLER", help="Run id, label or controller name.")],
    out: OutOption,
    scenario: ScenarioOption = None,
    formation: FormationOption = None,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the episode to fly.")] = 0,
    view: Annotated[str, typer.Option("--view", help="top, side (vertical plane start→goal) or 3d.")] = "3d",
    gif: Annotated[bool, typer.Option("--gif", help="Also write an animation next to --out (same name, .gif).")] = False,
    frames: Annotated[int, typer.Option("--frames", help="Frames of the animation (evenly spaced in time).")] = 80,
    device: DeviceOption = DEFAULT_DEVICE,
    registry: RegistryOption = None,
    json_output: JsonOption = False,
) -> None:
    """Fly one episode and draw the flight paths, obstacles, start points and formation slots."""
    with errors_to_exit(ctx):
        require_matplotlib()
        from ldectl.cli.plot_sources import fly_and_plot

        written = fly_and_plot(entry, out, scenario=scenario, formation=formation, seed=seed, view=view, gif=gif,
                               frames=frames, device=device, registry=Registry(registry))
    _done(ctx, json_output, written)


@plot_app.command("bars")
def bars(
    ctx: typer.Context,
    source: Annotated[Path, typer.Option("--from", help="JSON saved from `ldectl compare --json`.", show_default=False)],
    out: OutOption,
    metric: Annotated[list[str] | None, typer.Option("--metric", help="Metric to draw (repeatable; default: collision_rate "
                                                     "and completion_rate).", show_default=False)] = None,
    per_seed: Annotated[bool, typer.Option("--per-seed", help="One bar per run instead of per seed group.")] = False,
    json_output: JsonOption = False,
) -> None:
    """Grouped bars with 95% CI error bars from a saved compare result (one scenario or all-paper)."""
    with errors_to_exit(ctx):
        require_matplotlib()
        payload = load_compare_json(source)
        path = plot_compare_bars(payload, out, metric or None, per_seed=per_seed)
    _done(ctx, json_output, {"out": str(path), "from": str(source)})


def register(app: typer.Typer) -> None:
    app.add_typer(plot_app, name="plot")
