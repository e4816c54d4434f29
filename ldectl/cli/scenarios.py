"""`ldectl scenarios list|show`: the shipped scenarios and any scenario file."""

from __future__ import annotations

from typing import Annotated

import typer

from ldectl.cli.common import JsonOption, emit_json, errors_to_exit, state
from ldectl.cli.spec_views import PlotOption, print_scenario, table
from ldectl.specs import describe
from ldectl.specs.defaults import DEFAULT_SCENARIO

scenarios_app = typer.Typer(help="List the shipped scenarios; show one's obstacles and resolved values.", no_args_is_help=True)
RefArgument = Annotated[
    str, typer.Argument(metavar="NAME|PATH", help=f"A shipped scenario name ({DEFAULT_SCENARIO}) or a YAML file.")
]


@scenarios_app.command("list")
def list_scenarios(ctx: typer.Context, json_output: JsonOption = False) -> None:
    """List the shipped scenarios: name, kind, obstacles, whether any moves, description."""
    with errors_to_exit(ctx):
        rows = describe.scenario_rows()
    if json_output:
        emit_json({"scenarios": rows})
        return
    state(ctx).out.print(table(rows, ("name", "kind", "obstacles", "dynamic", "physics", "description")))


@scenarios_app.command("show")
def show_scenario(ctx: typer.Context, ref: RefArgument, json_output: JsonOption = False, plot: PlotOption = None) -> None:
    """Show a scenario: every resolved field, each obstacle's motion and peak speed (or the generator's parameters)."""
    with errors_to_exit(ctx):
        name, spec = describe.load_named(ref, "scenarios")
        summary = describe.scenario_summary(spec, name)
        if plot is not None:
            from ldectl.report.spec_plots import plot_scenario

            plot_scenario(spec, plot, title=name)
    if json_output:
        emit_json(summary)
        return
    print_scenario(state(ctx).out, summary)


def register(app: typer.Typer) -> None:
    app.add_typer(scenarios_app, name="scenarios")
