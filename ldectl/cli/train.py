"""`ldectl train`: build the experiment from a config and flags, train it into the registry.

``--seeds 0-4`` trains one run per seed in this process (a seed group, see
:mod:`ldectl.training.group_run`); ``--resume`` takes a run id, a group id or
a comma-separated list of run ids to continue together.

SIGINT and SIGTERM ask the trainer to stop after the current iteration; it
writes a checkpoint, the run is marked ``interrupted`` and the command exits
130. A second signal stops the process at once, even in the middle of
writing that checkpoint: one ``Error:`` line, exit 130, no traceback. The
run keeps its previous checkpoint (a half-written one is only a temporary
file, removed on resume) and lists as ``interrupted`` because its writer is gone.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from ldectl.cli.common import (
    AlgoOption,
    JsonOption,
    QuietOption,
    RegistryOption,
    SpecDeviceOption,
    ThreadsOption,
    emit_json,
    errors_to_exit,
    fail,
    state,
)
from ldectl.cli.exit_codes import ExitCode
from ldectl.specs.defaults import DEFAULT_FORMATION, DEFAULT_SCENARIO

SECOND_SIGNAL_MESSAGE = (
    "Error: interrupted again: stopped at once, without finishing the checkpoint: "
    "continue from the run's last checkpoint with `ldectl train --resume RUN_ID` (`ldectl runs list` shows it)\n"
)


@contextmanager
def stop_on_signals() -> Iterator[list[int]]:
    """Turn the first SIGINT/SIGTERM into a stop request (the yielded list records it); a second one ends the
    process at once with exit 130.

    The second signal does not raise KeyboardInterrupt: raised inside HDF5's
    writing or a finaliser, an exception can be swallowed (with a traceback
    printed) and the write would go on. ``os._exit`` stops for sure; the
    kernel releases the run's writer lock, and every file on disk is either
    whole or a temporary file.
    """
    received: list[int] = []
    previous: dict[int, Any] = {}

    def handler(signum: int, frame: Any) -> None:
        if received:  # second signal: stop now
            os.write(2, SECOND_SIGNAL_MESSAGE.encode())
            os._exit(int(ExitCode.INTERRUPTED))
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
    scenario: Annotated[
        str | None,
        typer.Option("--scenario", help=f"Shipped scenario name or YAML path (default: the config's, else {DEFAULT_SCENARIO}).",
                     show_default=False),
    ] = None,
    formation: Annotated[
        str | None,
        typer.Option("--formation", help=f"Shipped formation name or YAML path (default: the config's, else {DEFAULT_FORMATION}).",
                     show_default=False),
    ] = None,
    algo: AlgoOption = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="Experiment seed.")] = None,
    seeds: Annotated[
        str | None,
        typer.Option("--seeds", show_default=False,
                     help="Train several seeds in one process, each its own run: 0-4, 0,3,7 or 0-2,9."),
    ] = None,
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="Budget in frames (with --resume: the new total).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", min=1, help="Budget in finished episodes.")] = None,
    device: SpecDeviceOption = None,
    threads: ThreadsOption = None,
    registry: RegistryOption = None,
    name: Annotated[str | None, typer.Option("--name", help="Label for the run ([A-Za-z0-9._-], not a path).")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="Named hyperparameter set: paper (table 2, none of our departures), a tuned preset "
                                                       "(ldectl tune export), or a preset file.")] = None,
    resume: Annotated[str | None, typer.Option("--resume", help=(
        "Continue this run (or a group-… id, or RUN,RUN,…: together) where it stopped: exactly, unless it had finished and its replay was removed "
        "(training.keep_replay), when an empty buffer is refilled from the policy."))] = None,
    checkpoint: Annotated[
        str | None,
        typer.Option("--checkpoint", help="With --resume: continue from this checkpoint instead of last (best or step_N, "
                                          "e.g. when last is damaged); later checkpoints of the run are deleted.",
                     show_default=False),
    ] = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Train a policy into the registry (the command's help is :data:`TRAIN_HELP`)."""
    from ldectl.errors import UsageError
    from ldectl.sim.threads import prepare_process
    from ldectl.specs.experiment import BudgetSpec
    from ldectl.specs.resolve import TrainOverrides, resolve_experiment
    from ldectl.store.registry import Registry
    from ldectl.training.group_run import GROUP_PREFIX, resume_group, train_group
    from ldectl.training.run import train
    from ldectl.training.seeds import parse_seed_list

    app_state = state(ctx)
    with errors_to_exit(ctx):
        if steps is not None and episodes is not None:
            raise UsageError("--steps and --episodes both given", "train", "give one budget")
        if seeds is not None and (seed is not None or resume is not None):
            raise UsageError(f"--seeds with {'--seed' if seed is not None else '--resume'}", "train",
                             "give --seeds alone (a group resumes by its group id)")
        budget = BudgetSpec(steps=steps) if steps else BudgetSpec(episodes=episodes) if episodes else None
        if checkpoint is not None and resume is None:
            raise UsageError("--checkpoint without --resume", "train", "pass --resume RUN_ID to continue a run from a checkpoint")
        if checkpoint is not None and ("," in resume or resume.startswith(GROUP_PREFIX)):
            raise UsageError("--checkpoint with a group", "train", "resume the group's runs one by one to pick a checkpoint")
        thread_choice = prepare_process(threads)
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
        runs = Registry(registry)
        with stop_on_signals() as received:
            common = dict(device=device, observer=observer, should_stop=lambda: bool(received), threads=thread_choice)
            if seeds is not None:
                result: Any = train_group(spec, parse_seed_list(seeds), registry=runs, **common)
            elif resume is not None and ("," in resume or resume.startswith(GROUP_PREFIX)):
                result = resume_group([r for r in resume.split(",") if r], registry=runs, budget=budget, **common)
            else:
                result = train(spec, registry=runs, resume=resume, checkpoint=checkpoint, budget=budget, **common)
    if json_output:
        emit_json(result.to_json())
    elif not quiet:
        _report(app_state, result.runs if hasattr(result, "runs") else [result])
    if result.status == "interrupted":
        what, again = (f"group {result.group_id}", result.group_id) if hasattr(result, "group_id") else (
            f"run {result.run_id}", result.run_id)
        frames = max(r.frames for r in result.runs) if hasattr(result, "runs") else result.frames
        raise fail(f"interrupted: {what} checkpointed at frame {frames}: continue with `ldectl train --resume {again}`",
                   ExitCode.INTERRUPTED)


def _report(app_state: Any, results: list[Any]) -> None:
    """One summary line per run on stderr, the run ids on stdout."""
    for r in results:
        best = f"{r.best_score:+.3f}" if r.best_score is not None else "-"
        app_state.err.print(f"run {r.run_id} (seed {r.seed}) {r.status}: {r.frames} frames, {r.episodes} episodes, "
                            f"best score {best}")
        app_state.out.print(r.run_id)


TRAIN_HELP = f"Train a policy; with no arguments, LDE-MADDPG on {DEFAULT_SCENARIO} with {DEFAULT_FORMATION}."


def register(app: typer.Typer) -> None:
    app.command("train", help=TRAIN_HELP)(train_command)
