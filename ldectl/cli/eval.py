"""`ldectl eval NAME`: fly a controller (later also a trained run) over a seeded episode set."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import JsonOption, QuietOption, ThreadsOption, emit_json, errors_to_exit, state

DeviceOption = Annotated[str, typer.Option("--device", help="Where the world runs: auto, cpu or cuda.")]


def eval_command(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(metavar="RUN_ID|CONTROLLER", help="A run id or a controller (straight, apf).")],
    scenario: Annotated[
        str | None,
        typer.Option("--scenario", help="Scenario name or YAML path [default: s7, as train].", show_default=False),
    ] = None,
    random: Annotated[
        int | None,
        typer.Option("--random", min=1, help="Fly N seeded random scenarios (N episodes) instead of --scenario.",
                     show_default=False),
    ] = None,
    formation: Annotated[
        str | None,
        typer.Option("--formation", help="Formation name or YAML path [default: diamond-9, as train].", show_default=False),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="Episodes, run as one batch [default: 100].", show_default=False)
    ] = None,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the first episode; episode i uses seed + i.")] = 0,
    save_trajectories: Annotated[
        Path | None,
        typer.Option("--save-trajectories", help="Write every step of every episode to this HDF5 file.", show_default=False),
    ] = None,
    device: DeviceOption = "auto",
    threads: ThreadsOption = None,
    registry: Annotated[
        Path | None, typer.Option("--registry", help="Registry of trained runs [default: $LDECTL_REGISTRY, else ./registry].",
                                  show_default=False)
    ] = None,
    checkpoint: Annotated[
        str, typer.Option("--checkpoint", help="Which checkpoint of a run to fly: best or last.")
    ] = "best",
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Evaluate a policy: SPEC §9 metrics with mean, std and 95% bootstrap CI over the episodes."""
    from ldectl.evaluation.policies import evaluate_named
    from ldectl.sim.threads import prepare_process

    app_state = state(ctx)
    with errors_to_exit(ctx), _progress(app_state.err, app_state.progress_enabled(json_output, quiet)) as progress:
        prepare_process(threads)
        result = evaluate_named(
            name, scenario=scenario, random=random, formation=formation, episodes=episodes, seed=seed,
            device=device, save_trajectories=save_trajectories, progress=progress,
            registry=registry, checkpoint=checkpoint, record=True,
        )
    payload = result.to_json()
    if json_output:
        emit_json(payload)
        return
    app_state.out.print(_table(payload))
    if save_trajectories is not None:
        app_state.out.print(f"wrote {save_trajectories}")


def _table(payload: dict[str, Any]) -> Table:
    title = f"{payload['policy']} on {payload['scenario']} / {payload['formation']}"
    caption = f"{payload['episodes']} episodes from seed {payload['seed']}; energy model {payload['energy_model']}"
    table = Table("metric", "mean", "std", "95% CI", "n", title=title, caption=caption)
    for key, summary in payload["metrics"].items():
        ci = summary["ci95"]
        table.add_row(
            key, _number(summary["mean"]), _number(summary["std"]),
            "-" if ci is None else f"[{_number(ci[0])}, {_number(ci[1])}]", str(summary["n"]),
        )
    return table


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


class _progress:
    """A rich progress bar on stderr (only when enabled) as the runner's progress callback."""

    def __init__(self, console: Any, enabled: bool) -> None:
        self.console, self.enabled = console, enabled
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> Any:
        if not self.enabled:
            return None
        from rich.progress import Progress

        self._bar = Progress(console=self.console, transient=True)
        self._bar.start()
        self._task = self._bar.add_task("episodes", total=None)
        return self._update

    def _update(self, finished: int, total: int) -> None:
        self._bar.update(self._task, completed=finished, total=total)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
