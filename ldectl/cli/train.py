"""`ldectl train`: build the experiment from a config and flags, train it into the registry.

SIGINT and SIGTERM ask the trainer to stop after the current iteration; it
writes a checkpoint, the run is marked ``interrupted`` and the command exits
130. A second signal stops at once (still exit 130, without a checkpoint).
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from ldectl.cli.common import JsonOption, QuietOption, emit_json, errors_to_exit, fail, state
from ldectl.cli.exit_codes import ExitCode
from ldectl.cli.runs import RegistryOption


@contextmanager
def stop_on_signals() -> Iterator[list[int]]:
    """Turn the first SIGINT/SIGTERM into a stop request (the yielded list records it)."""
    received: list[int] = []
    previous: dict[int, Any] = {}

    def handler(signum: int, frame: Any) -> None:
        if received:  # second signal: stop now
            raise KeyboardInterrupt
        received.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread: signals stay with the caller
            pass
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


class RichProgress:
    """The trainer's observer: one rich bar on stderr with live reward, completion and collision."""

    def __init__(self, console: Any) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[unit]}"),
            TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[live]}"),
            console=console, transient=False,
        )
        self.task: Any = None

    def start(self, snapshot: Any) -> None:
        self.progress.start()
        self.task = self.progress.add_task("train", total=snapshot.total, completed=snapshot.done, unit=snapshot.unit, live="")

    def update(self, s: Any) -> None:
        parts = []
        if s.swarm_reward is not None:
            parts.append(f"reward {s.swarm_reward:8.2f}  completion {s.completion:5.1%}  collision {s.collision:5.1%}")
        if s.best_score is not None:
            parts.append(f"best {s.best_score:+.3f}")
        self.progress.update(self.task, completed=min(s.done, s.total), live="  ".join(parts))

    def stop(self) -> None:
        self.progress.stop()


def train_command(
    ctx: typer.Context,
    config: Annotated[Path | None, typer.Option("--config", help="Experiment YAML; flags override its fields.")] = None,
    scenario: Annotated[str | None, typer.Option("--scenario", help="Shipped scenario name or YAML path.")] = None,
    formation: Annotated[str | None, typer.Option("--formation", help="Shipped formation name or YAML path.")] = None,
    algo: Annotated[str | None, typer.Option("--algo", help="lde-maddpg, gat-maddpg, maddpg, qmix, vdn or roma.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="Experiment seed.")] = None,
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="Budget in frames (with --resume: the new total).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", min=1, help="Budget in finished episodes.")] = None,
    device: Annotated[str | None, typer.Option("--device", help="auto, cpu or cuda.")] = None,
    registry: RegistryOption = None,
    name: Annotated[str | None, typer.Option("--name", help="Label for the run ([A-Za-z0-9._-], not a path).")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="Named hyperparameter set: paper (table 2).")] = None,
    resume: Annotated[str | None, typer.Option("--resume", help="Continue this run exactly where it stopped.")] = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Train a policy; with no arguments, LDE-MADDPG on s7 with diamond-9."""
    from ldectl.errors import UsageError
    from ldectl.specs.experiment import BudgetSpec
    from ldectl.specs.resolve import TrainOverrides, resolve_experiment
    from ldectl.store.registry import Registry
    from ldectl.training.run import train

    app_state = state(ctx)
    with errors_to_exit(ctx):
        if steps is not None and episodes is not None:
            raise UsageError("--steps and --episodes both given", "train", "give one budget")
        budget = BudgetSpec(steps=steps) if steps else BudgetSpec(episodes=episodes) if episodes else None
        if resume is not None:
            fixed = {"--config": config, "--scenario": scenario, "--formation": formation, "--algo": algo,
                     "--seed": seed, "--name": name, "--preset": preset}
            given = [flag for flag, value in fixed.items() if value is not None]
            if given:
                raise UsageError(f"{', '.join(given)} cannot change a resumed run", "--resume",
                                 "resume with only --steps/--episodes/--device, or train a new run")
            spec = None
        else:
            overrides = TrainOverrides(scenario=scenario, formation=formation, algo=algo, seed=seed, steps=steps,
                                       episodes=episodes, device=device, name=name, preset=preset)
            spec = resolve_experiment(config, overrides)
            budget = None  # already in the spec
        observer = RichProgress(app_state.err) if app_state.progress_enabled(json_output, quiet) else None
        with stop_on_signals() as received:
            result = train(spec, registry=Registry(registry), resume=resume, budget=budget, device=device,
                           observer=observer, should_stop=lambda: bool(received))
    if json_output:
        emit_json(result.to_json())
    elif not quiet:
        best = f"{result.best_score:+.3f}" if result.best_score is not None else "-"
        app_state.err.print(f"run {result.run_id} {result.status}: {result.frames} frames, {result.episodes} episodes, "
                            f"best score {best}")
        app_state.out.print(result.run_id)
    if result.status == "interrupted":
        raise fail(f"interrupted: run {result.run_id} checkpointed at frame {result.frames}: "
                   f"continue with `ldectl train --resume {result.run_id}`", ExitCode.INTERRUPTED)


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
