"""The ``ldectl`` command: the top-level typer app and its command groups.

Each command group lives in its own module and exposes ``register(app)``.
"""

from __future__ import annotations

from typing import Annotated

import typer

from ldectl import __version__
from ldectl.cli.common import AppState

app = typer.Typer(
    name="ldectl",
    help="Train, evaluate and compare multi-agent policies for drone-swarm formation flight.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ldectl {__version__}")
        raise typer.Exit(0)


@app.callback()
def main(
    ctx: typer.Context,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    ctx.obj = AppState(debug=debug)


# Command groups: each module's register(app) adds its commands.
from ldectl.cli import (  # noqa: E402
    bench,
    compare,
    formations,
    plot,
    runs,
    scenarios,
    spec,
    train,
    validate,
)
from ldectl.cli import eval as eval_  # noqa: E402  (the module is named after its command)

for _module in (
    compare,
    plot,
    validate,
    formations,
    scenarios,
    spec,
    train,
    runs,
    eval_,
    bench,
):
    _module.register(app)


def run() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":  # python -m ldectl.cli.main
    run()
