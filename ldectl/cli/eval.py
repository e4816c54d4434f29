"""`ldectl eval NAME`: fly a controller or a trained run, optionally under a safety shield, over a seeded episode set."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ldectl.cli.common import (
    DeviceOption,
    EpisodeSeedOption,
    EpisodesOption,
    FormationOption,
    JsonOption,
    QuietOption,
    RandomOption,
    RegistryOption,
    ScenarioOption,
    StepCheckpointOption,
    ThreadsOption,
    emit_json,
    errors_to_exit,
    state,
)
from ldectl.specs.defaults import DEFAULT_DEVICE


def eval_command(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(metavar="RUN_ID|CONTROLLER", help="A run id or label, or a controller (straight, apf, cbf, orca).")],
    scenario: ScenarioOption = None,
    random: RandomOption = None,
    formation: FormationOption = None,
    episodes: EpisodesOption = None,
    seed: EpisodeSeedOption = 0,
    save_trajectories: Annotated[
        Path | None,
        typer.Option("--save-trajectories", help="Write every step of every episode to this HDF5 file.", show_default=False),
    ] = None,
    device: DeviceOption = DEFAULT_DEVICE,
    threads: ThreadsOption = None,
    registry: RegistryOption = None,
    checkpoint: StepCheckpointOption = "best",
    shield: Annotated[
        str | None,
        typer.Option("--shield", help="Fly the policy through a safety filter: cbf (the control-barrier-function shield).",
                     show_default=False),
    ] = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Evaluate a policy: docs/metrics.md metrics with mean, std and 95% bootstrap CI over the episodes."""
    from ldectl.evaluation.policies import evaluate_named
    from ldectl.sim.threads import prepare_process

    app_state = state(ctx)
    with errors_to_exit(ctx), _progress(app_state.err, app_state.progress_enabled(json_output, quiet)) as progress:
        prepare_process(threads)
        result = evaluate_named(
            name, scenario=scenario, random=random, formation=formation, episodes=episodes, seed=seed,
            device=device, save_trajectories=save_trajectories, progress=progress,
            registry=registry, checkpoint=checkpoint, record=True, shield=shield,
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
