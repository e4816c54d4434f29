"""Pieces every command shares: the options, JSON output, and the error boundary.

Commands stay thin: parse, call one library function inside :func:`errors_to_exit`,
render with :func:`emit_json` or a rich table on stderr/stdout. An option that
several commands take with one meaning is defined here once, and its help
quotes the default from where the default lives (a spec model, the registry).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import traceback
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from ldectl.cli.exit_codes import ExitCode, exit_code_for
from ldectl.errors import LdectlError, one_line
from ldectl.specs.defaults import DEFAULT_EVAL_EPISODES, DEFAULT_FORMATION, DEFAULT_SCENARIO, DEVICE_CHOICES
from ldectl.specs.experiment import ALGORITHM_NAMES, ExperimentSpec
from ldectl.store.disk import DISK_ERRNOS, disk_error
from ldectl.store.registry import DEFAULT_REGISTRY_DIR, REGISTRY_ENV_VAR

SCHEMA_VERSION = 1

_DEVICES = f"{', '.join(DEVICE_CHOICES[:-1])} or {DEVICE_CHOICES[-1]}"
_DEVICE_MEANING = ExperimentSpec.model_fields["device"].description


def quiet_stderr(ctx: typer.Context) -> None:
    """Silence Python warnings and log messages until the command ends, so that under ``--json`` stderr
    carries nothing but a possible ``Error:`` line (restored when the command's context closes)."""
    catcher = warnings.catch_warnings()
    catcher.__enter__()
    warnings.simplefilter("ignore")
    disabled = logging.root.manager.disable
    logging.disable(logging.CRITICAL)

    def restore() -> None:
        logging.disable(disabled)
        catcher.__exit__(None, None, None)

    ctx.call_on_close(restore)


def _json_mode(ctx: typer.Context, value: bool) -> bool:
    if value:
        quiet_stderr(ctx)
    return value


JsonOption = Annotated[
    bool,
    typer.Option("--json", help="Print one JSON object on stdout and nothing else (no warnings on stderr).",
                 callback=_json_mode),
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")]
RegistryOption = Annotated[
    Path | None,
    typer.Option(
        "--registry", help=f"Registry folder (default: ${REGISTRY_ENV_VAR}, else ./{DEFAULT_REGISTRY_DIR}).", show_default=False
    ),
]
DeviceOption = Annotated[str, typer.Option("--device", help=f"{_DEVICES}. {_DEVICE_MEANING}")]  # default: DEFAULT_DEVICE
# --device as an override of the experiment spec's `device`: None keeps the spec's
SpecDeviceOption = Annotated[
    str | None,
    typer.Option("--device", help=f"{_DEVICES} (default: the spec's). {_DEVICE_MEANING}", show_default=False),
]
ScenarioOption = Annotated[
    str | None,
    typer.Option(
        "--scenario", help=f"Scenario name or YAML path (default: the run's, else {DEFAULT_SCENARIO}).", show_default=False
    ),
]
FormationOption = Annotated[
    str | None,
    typer.Option(
        "--formation", help=f"Formation name or YAML path (default: the run's, else {DEFAULT_FORMATION}).", show_default=False
    ),
]
RandomOption = Annotated[
    int | None,
    typer.Option(
        "--random",
        min=1,
        help="Fly N seeded random scenarios (one episode each): of the `random` scenario, or of the random scenario "
        "--scenario names (e.g. random-dense).",
        show_default=False,
    ),
]
EpisodesOption = Annotated[
    int | None,
    typer.Option(
        "--episodes", min=1, help=f"Episodes per policy, flown as one batch (default: {DEFAULT_EVAL_EPISODES}).",
        show_default=False,
    ),
]
EpisodeSeedOption = Annotated[int, typer.Option("--seed", min=0, help="Seed of the first episode; episode i uses seed + i.")]
AlgoOption = Annotated[
    str | None,
    typer.Option("--algo", help=f"Learner: {', '.join(ALGORITHM_NAMES)} (default: the experiment's, "
                 f"{ExperimentSpec().algorithm.kind})."),
]
CheckpointOption = Annotated[str, typer.Option("--checkpoint", help="Which checkpoint of a run to fly: best or last.")]
StepCheckpointOption = Annotated[
    str,
    typer.Option("--checkpoint", help="Which checkpoint of a run to fly: best, last, or step_N (an older file listed by "
                                      "`ldectl runs show`, e.g. when last is damaged)."),
]
ThreadsOption = Annotated[
    int | None,
    typer.Option(
        "--threads", min=1, show_default=False,
        help="Intra-op threads [default: $LDECTL_THREADS, $OMP_NUM_THREADS, $SLURM_CPUS_PER_TASK, else the CPUs "
             "this process may use that other processes leave free].",
    ),
]


@dataclass
class AppState:
    """What the top-level callback hands to every command (via ``ctx.obj``)."""

    debug: bool = False
    out: Console = field(default_factory=lambda: Console(no_color=bool(os.environ.get("NO_COLOR")) or None))
    err: Console = field(default_factory=lambda: Console(stderr=True, no_color=bool(os.environ.get("NO_COLOR")) or None))

    def progress_enabled(self, json_output: bool = False, quiet: bool = False) -> bool:
        """Progress bars only on a TTY, never under --json or --quiet."""
        return not (json_output or quiet) and sys.stderr.isatty()


def state(ctx: typer.Context) -> AppState:
    root = ctx.find_root()
    if not isinstance(root.obj, AppState):
        root.obj = AppState()
    return root.obj


def emit_json(payload: dict[str, Any]) -> None:
    """Write one JSON object (with ``schema_version``) to stdout."""
    body = {"schema_version": SCHEMA_VERSION, **payload}
    sys.stdout.write(json.dumps(body, default=_json_default) + "\n")
    sys.stdout.flush()


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "model_dump"):
        return o.model_dump(mode="json")
    return str(o)


def fail(message: str, code: ExitCode) -> typer.Exit:
    """Print one ``Error:`` line on stderr (newlines flattened, length capped) and return the Exit to raise."""
    sys.stderr.write(f"Error: {one_line(message, 4000)}\n")
    return typer.Exit(int(code))


@contextmanager
def errors_to_exit(ctx: typer.Context) -> Iterator[None]:
    """Turn library errors into an ``Error:`` line and the documented exit code.

    No traceback unless ``--debug``. ``KeyboardInterrupt`` exits 130 (callers that
    must save state catch it themselves first).
    """
    debug = state(ctx).debug
    try:
        yield
    except (typer.Exit, typer.Abort):
        raise
    except LdectlError as exc:
        if debug:
            traceback.print_exc()
        raise fail(exc.line(), exit_code_for(exc)) from None
    except KeyboardInterrupt:
        raise fail("interrupted", ExitCode.INTERRUPTED) from None
    except OSError as exc:
        if debug:
            traceback.print_exc()
        if exc.errno in DISK_ERRNOS:  # a write the library did not name: still the disk's refusal, not a bug
            raise fail(disk_error(exc, exc.filename, "write").line(), ExitCode.CHECKPOINT) from None
        raise fail(f"unexpected {type(exc).__name__}: {exc}: rerun with --debug for the traceback", ExitCode.UNEXPECTED) from None
    except Exception as exc:  # the boundary: anything else is a bug, reported once
        if debug:
            traceback.print_exc()
        raise fail(f"unexpected {type(exc).__name__}: {exc}: rerun with --debug for the traceback", ExitCode.UNEXPECTED) from None
