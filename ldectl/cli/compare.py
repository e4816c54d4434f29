"""`ldectl compare`: several runs and controllers on one seeded episode set."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ldectl.cli.common import (
    CheckpointOption,
    DeviceOption,
    EpisodeSeedOption,
    EpisodesOption,
    JsonOption,
    QuietOption,
    RandomOption,
    RegistryOption,
    ThreadsOption,
    emit_json,
    errors_to_exit,
    state,
)
from ldectl.report import require_matplotlib
from ldectl.report.bars import plot_compare_bars
from ldectl.specs.defaults import DEFAULT_DEVICE, DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.store.registry import Registry


def compare_command(
    ctx: typer.Context,
    entries: Annotated[
        list[str],
        typer.Argument(metavar="ENTRY", help="Run ids, run labels or controller names (straight, apf, cbf, orca); "
                       "append +cbf to fly one under the CBF shield (RUN+cbf).", show_default=False),
    ],
    scenario: Annotated[
        str | None,
        typer.Option(
            "--scenario",
            help=(
                "Scenario name or YAML path, or `all-paper` for s1-s8 (default: the runs' common scenario, "
                f"else {DEFAULT_SCENARIO})."
            ),
            show_default=False,
        ),
    ] = None,
    random: RandomOption = None,
    formation: Annotated[
        list[str] | None,
        typer.Option(
            "--formation",
            help=(
                f"Formation name or YAML path (default: the runs' common formation, else {DEFAULT_FORMATION}). "
                "Repeat it for the swarm-size report: the comparison at each formation, one table and (--plot) one "
                "figure of completion, collision, timeout and flight time against N."
            ),
            show_default=False,
        ),
    ] = None,
    episodes: EpisodesOption = None,
    seed: EpisodeSeedOption = 0,
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="Entry to pair every other entry against.", show_default=False)
    ] = None,
    metric: Annotated[
        list[str] | None,
        typer.Option("--metric", help="Metric for the table and --plot (repeatable; default: all in the table, "
                     "collision_rate and completion_rate in plots).", show_default=False),
    ] = None,
    per_seed: Annotated[bool, typer.Option("--per-seed", help="Also show each run of a seed group.")] = False,
    plot: Annotated[Path | None, typer.Option("--plot", help="Write grouped CI bars to this PNG.", show_default=False)] = None,
    checkpoint: CheckpointOption = "best",
    device: DeviceOption = DEFAULT_DEVICE,
    threads: ThreadsOption = None,
    registry: RegistryOption = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Evaluate every entry on the same episodes and tabulate docs/metrics.md metrics with 95% CIs."""
    # The comparison library and the tables load scipy.stats: imported when the command runs, not at CLI start-up.
    from ldectl.evaluation.compare import CompareRequest, RunnerBackend, run_compare, validate_metrics
    from ldectl.report.tables import render_compare
    from ldectl.sim.threads import prepare_process

    app_state = state(ctx)
    progress = app_state.err.log if app_state.progress_enabled(json_output, quiet) else None
    with errors_to_exit(ctx):
        prepare_process(threads)
        metric = validate_metrics(metric)
        if plot is not None:  # fail before the evaluations, not after
            require_matplotlib()
        formations = list(formation or [])
        request = CompareRequest(entries, scenario=scenario, random=random,
                                 formation=formations[0] if len(formations) == 1 else None, episodes=episodes,
                                 seed=seed, baseline=baseline)
        runs = Registry(registry)
        backend = RunnerBackend(runs, device=device, checkpoint=checkpoint)
        if len(formations) > 1:
            from ldectl.evaluation.compare.sizes import run_size_compare
            from ldectl.report.sizes import plot_sizes, sizes_table

            payload = run_size_compare(request, formations, registry=runs, backend=backend, progress=progress)
            if plot is not None:
                plot_sizes(payload, plot)
        else:
            payload = run_compare(request, registry=runs, backend=backend, progress=progress)
            if plot is not None:
                plot_compare_bars(payload, plot, metric or None, per_seed=per_seed)
    if json_output:
        emit_json(payload)
        return
    if len(formations) > 1:
        app_state.out.print(sizes_table(payload))
    else:
        render_compare(app_state.out, payload, metric or None, per_seed=per_seed)
    if plot is not None:
        app_state.out.print(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    app.command("compare")(compare_command)
