"""`ldectl validate PATH...`: check scenario, formation and experiment files of any mix."""

from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit, state
from ldectl.cli.exit_codes import ExitCode
from ldectl.specs.validate import validate_paths

PathsArgument = Annotated[
    list[Path],
    typer.Argument(
        metavar="PATH...", show_default=False, help="Spec files (or folders of them); each file's kind is read from its content."
    ),
]


def validate(ctx: typer.Context, paths: PathsArgument, json_output: JsonOption = False) -> None:
    """Check spec files: one OK line per valid file, an Error line per invalid one; exit 3 if any failed."""
    with errors_to_exit(ctx):
        checks = validate_paths(paths)
    for check in checks:
        if check.ok and not json_output:
            typer.echo(f"OK {check.path} ({check.kind})")
        elif not check.ok:
            if state(ctx).debug and check.exception is not None:
                traceback.print_exception(check.exception)
            sys.stderr.write(f"Error: {check.error}\n")
    if json_output:
        emit_json({"files": [check.as_json() for check in checks]})
    if not all(check.ok for check in checks):
        raise typer.Exit(int(ExitCode.INVALID_SPEC))


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
