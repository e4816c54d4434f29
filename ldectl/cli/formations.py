"""`ldectl formations list|show`: the shipped formations and any formation file."""

from __future__ import annotations

from typing import Annotated

import typer

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit, state
from ldectl.cli.spec_views import PlotOption, print_formation, table
from ldectl.specs import describe
from ldectl.specs.defaults import DEFAULT_FORMATION

formations_app = typer.Typer(help="List the shipped formations; show one's slots.", no_args_is_help=True)
RefArgument = Annotated[
    str, typer.Argument(metavar="NAME|PATH", help=f"A shipped formation name ({DEFAULT_FORMATION}) or a YAML file.")
]


@formations_app.command("list")
def list_formations(ctx: typer.Context, json_output: JsonOption = False) -> None:
    """List the shipped formations: name, kind, number of slots, description."""
    with errors_to_exit(ctx):
        rows = describe.formation_rows()
    if json_output:
        emit_json({"formations": rows})
        return
    state(ctx).out.print(table(rows, ("name", "kind", "count", "description")))


@formations_app.command("show")
def show_formation(ctx: typer.Context, ref: RefArgument, json_output: JsonOption = False, plot: PlotOption = None) -> None:
    """Show a formation: slot offsets in metres, the closest pair, every resolved field."""
    with errors_to_exit(ctx):
        name, spec = describe.load_named(ref, "formations")
        summary = describe.formation_summary(spec, name)
        if plot is not None:
            from ldectl.report.spec_plots import plot_formation

            plot_formation(spec, plot, title=name)
    if json_output:
        emit_json(summary)
        return
    print_formation(state(ctx).out, summary)


def register(app: typer.Typer) -> None:
    app.add_typer(formations_app, name="formations")
