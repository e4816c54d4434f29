"""`ldectl spec schema KIND`: the JSON Schema of a spec file, for editor completion."""

from __future__ import annotations

import json
from enum import Enum
from typing import Annotated

import typer

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit
from ldectl.specs import describe

spec_app = typer.Typer(help="The spec file formats.", no_args_is_help=True)


class SpecKindChoice(str, Enum):
    scenario = "scenario"
    formation = "formation"
    experiment = "experiment"
    sweep = "sweep"
    tune = "tune"


@spec_app.command("schema")
def schema(
    ctx: typer.Context,
    kind: Annotated[SpecKindChoice, typer.Argument(metavar="KIND", help="scenario, formation, experiment, sweep or tune.")],
    json_output: JsonOption = False,
) -> None:
    """Print the JSON Schema of a spec kind (save it and point your editor's YAML support at it)."""
    with errors_to_exit(ctx):
        body = describe.spec_schema(kind.value)
    if json_output:
        emit_json({"kind": kind.value, "schema": body})
        return
    typer.echo(json.dumps(body, indent=2, ensure_ascii=False))


def register(app: typer.Typer) -> None:
    app.add_typer(spec_app, name="spec")
