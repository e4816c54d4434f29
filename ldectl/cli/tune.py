"""`ldectl tune`: an equal hyperparameter budget for every learner, on Optuna.

``ldectl tune SPACE.yaml`` (short for ``tune run``) runs the study of the
space for one learner; ``tune status STUDY`` and ``tune export STUDY
--preset NAME`` read it. The study is stored in the registry, so running
the same command again after a kill continues it.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table
from typer.core import TyperGroup

from ldectl.cli.common import AlgoOption, DeviceOption, JsonOption, RegistryOption, emit_json, errors_to_exit, state
from ldectl.specs.defaults import DEFAULT_DEVICE


class _RunByDefault(TyperGroup):
    """``ldectl tune SPACE.yaml ...`` means ``ldectl tune run SPACE.yaml ...``."""

    def resolve_command(self, ctx: Any, args: list[str]) -> tuple[Any, Any, list[str]]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().resolve_command(ctx, args)


tune_app = typer.Typer(cls=_RunByDefault, help="Tune a learner's hyperparameters with an equal budget (Optuna).",
                       no_args_is_help=True)


@tune_app.command("run")
def run_command(
    ctx: typer.Context,
    space: Annotated[Path, typer.Argument(metavar="SPACE.yaml", help="Search-space file (see `ldectl spec schema tune`).")],
    trials: Annotated[int | None, typer.Option("--trials", min=1, help="Trials in the study (default: the space's budget).")] = None,
    jobs: Annotated[int, typer.Option("--jobs", min=1, help="Workers tuning the study at once (local processes or SLURM jobs).")] = 1,
    executor: Annotated[
        str, typer.Option("--executor", help="local (processes of this machine) or slurm (a job array, the space's resources).")
    ] = "local",
    wait: Annotated[bool, typer.Option("--wait", help="With slurm: block until the workers have left the queue.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="With slurm: print the job script, submit nothing.")] = False,
    logs: Annotated[
        Path | None,
        typer.Option("--logs", help="With slurm: submitit's job folder (default: slurm-logs/tune-STUDY beside the registry).",
                     show_default=False),
    ] = None,
    algo: AlgoOption = None,
    registry: RegistryOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
    json_output: JsonOption = False,
) -> None:
    """Run (or continue) the study of SPACE for one learner until it has --trials trials."""
    from ldectl.errors import UsageError
    from ldectl.tune.workers import TuneRequest, run_local

    with errors_to_exit(ctx):
        if executor not in ("local", "slurm"):
            raise UsageError(f"executor '{executor}'", "--executor", "use local or slurm")
        if executor == "local" and (wait or dry_run or logs is not None):
            raise UsageError("--wait, --dry-run and --logs are for --executor slurm", "tune run", "drop them, or add --executor slurm")
        request = TuneRequest(str(space), algo, trials, str(registry) if registry else None, device)
        received: list[int] = []
        previous = {sig: signal.signal(sig, lambda signum, frame: received.append(signum)) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if executor == "slurm":
                payload = _run_slurm(ctx, request, jobs, wait=wait, dry_run=dry_run, logs=logs, json_output=json_output,
                                     should_stop=lambda: bool(received))
            else:
                status = run_local(request, jobs, lambda: bool(received))
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)
    if executor == "slurm":
        if json_output:
            emit_json(payload)
        elif "script" in payload:
            state(ctx).out.print(payload["script"], markup=False, highlight=False, soft_wrap=True)
        elif payload.get("status") is not None:
            _show(ctx, payload["status"], False)
        else:
            state(ctx).out.print(f"submitted {len(payload['slurm_jobs'])} workers of study {payload['study']}: "
                                 f"{', '.join(payload['slurm_jobs'])}; follow with `ldectl tune status {payload['study']}`")
        return
    _show(ctx, status, json_output)


def _run_slurm(
    ctx: typer.Context, request: Any, jobs: int, *, wait: bool, dry_run: bool, logs: Path | None, json_output: bool,
    should_stop: Any,
) -> dict[str, Any]:
    """Submit ``jobs`` workers of the request's study as a SLURM array (or print its script); with ``wait``, the
    study's status once they have left the queue."""
    from ldectl.sweep.runner import wait_for_queue
    from ldectl.tune.slurm import array_name, job_script, logs_folder, submit_workers
    from ldectl.tune.study import open_study, study_name, study_status
    from ldectl.tune.workers import resolve_request

    spec, algo, _, reg = resolve_request(request)
    study = study_name(spec, algo)
    folder = logs_folder(reg, study, logs)
    payload: dict[str, Any] = {"study": study, "executor": "slurm", "registry": str(reg.root.resolve()), "logs": str(folder)}
    if dry_run:
        return {**payload, "script": job_script(folder, spec.resources, study, jobs)}
    ids = submit_workers(request, jobs, spec.resources, folder, study)
    payload["slurm_jobs"] = ids
    if wait:
        show = None if json_output else (lambda line: state(ctx).err.print(line))
        wait_for_queue(array_name(study), set(ids), stop_requested=should_stop, on_event=show)
        payload["status"] = study_status(open_study(reg, study)).to_json()
    return payload


@tune_app.command("status")
def status_command(
    ctx: typer.Context,
    study: Annotated[str, typer.Argument(metavar="STUDY", help="Study name (<space name>-<learner>).")],
    registry: RegistryOption = None,
    json_output: JsonOption = False,
) -> None:
    """Show a study: trials by state, the best trial and its parameters."""
    from ldectl.store.registry import Registry
    from ldectl.tune.study import open_study, study_status

    with errors_to_exit(ctx):
        status = study_status(open_study(Registry(registry), study)).to_json()
    _show(ctx, status, json_output)


@tune_app.command("export")
def export_command(
    ctx: typer.Context,
    study: Annotated[str, typer.Argument(metavar="STUDY", help="Study name (<space name>-<learner>).")],
    preset: Annotated[str, typer.Option("--preset", help="Name of the preset to write ([A-Za-z0-9_-]).")],
    out: Annotated[Path | None, typer.Option("--out", help="Write here instead of the shipped presets folder.")] = None,
    registry: RegistryOption = None,
    json_output: JsonOption = False,
) -> None:
    """Write the study's best trial as a preset for `ldectl train --preset NAME`."""
    from ldectl.store.registry import Registry
    from ldectl.tune.export import export_preset
    from ldectl.tune.study import open_study

    with errors_to_exit(ctx):
        path, written = export_preset(open_study(Registry(registry), study), preset, out)
    if json_output:
        emit_json({"preset": written.name, "path": str(path), "algorithm": written.algorithm, "values": written.values,
                   "study": written.study})
        return
    state(ctx).out.print(str(path))


def _show(ctx: typer.Context, status: dict[str, Any], json_output: bool) -> None:
    if json_output:
        emit_json(status)
        return
    table = Table(title=f"study {status['study']}: " + ", ".join(f"{n} {s}" for s, n in sorted(status["states"].items())))
    for column in ("trial", "state", "value", "run", "parameters"):
        table.add_column(column)
    for t in status["trials"]:
        value = "-" if t["value"] is None else f"{t['value']:+.4f}"
        params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in t["params"].items())
        table.add_row(str(t["number"]), t["state"], value, t["run_id"] or "-", params)
    state(ctx).out.print(table)
    best = status["best"]
    if best is not None:
        state(ctx).out.print(f"best: trial {best['number']} value {best['value']:+.4f}")


def register(app: typer.Typer) -> None:
    app.add_typer(tune_app, name="tune")
