"""Pieces every command shares: the option set, JSON output, and the error boundary.

Commands stay thin: parse, call one library function inside :func:`errors_to_exit`,
render with :func:`emit_json` or a rich table on stderr/stdout.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Annotated, Any

import typer
from rich.console import Console

from ldectl.cli.exit_codes import ExitCode, exit_code_for
from ldectl.errors import LdectlError

SCHEMA_VERSION = 1

JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout and nothing else.")]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")]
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
    """Print an ``Error:`` line on stderr and return the Exit to raise."""
    sys.stderr.write(f"Error: {message}\n")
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
    except Exception as exc:  # the boundary: anything else is a bug, reported once
        if debug:
            traceback.print_exc()
        raise fail(f"unexpected {type(exc).__name__}: {exc}: rerun with --debug for the traceback", ExitCode.UNEXPECTED) from None
