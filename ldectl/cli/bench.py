"""`ldectl bench env` (and, from the training side, `bench train`): throughput figures.

``bench`` is a sub-app so each benchmark is one command of the group.
"""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from ldectl.cli.common import DeviceOption, JsonOption, ThreadsOption, emit_json, errors_to_exit, state
from ldectl.specs.defaults import DEFAULT_DEVICE

bench_app = typer.Typer(help="Measure simulator and training throughput.", no_args_is_help=True)


@bench_app.command("env")
def bench_env_command(
    ctx: typer.Context,
    envs: Annotated[int, typer.Option("--envs", min=1, help="Parallel environments B.")] = 1024,
    agents: Annotated[int, typer.Option("--agents", min=1, help="Drones per environment N (a grid formation).")] = 10,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Timed steps (after a short warm-up).")] = 200,
    scenario: Annotated[str, typer.Option("--scenario", help="Scenario name or YAML path.")] = "s3",
    device: DeviceOption = DEFAULT_DEVICE,
    threads: ThreadsOption = None,
    json_output: JsonOption = False,
) -> None:
    """Time full World.step calls (dynamics, obstacles, observation, reward, metrics) with random actions."""
    from ldectl.sim.bench import bench_env
    from ldectl.sim.device import resolve_device
    from ldectl.sim.threads import prepare_process

    with errors_to_exit(ctx):
        choice = prepare_process(threads)
        figures = bench_env(envs, agents, steps, resolve_device(device), scenario)
    payload = {
        "agent_steps_per_s": figures["agent_steps_per_s"],
        "env_steps_per_s": figures["env_steps_per_s"],
        "envs": figures["num_envs"],
        "agents": figures["num_agents"],
        "steps": figures["steps"],
        "device": figures["device"],
        "scenario": figures["scenario"],
        "step_ms": figures["step_ms"],
        "threads": figures["threads"],
        "threads_source": choice.source,
        "cpu_ms_per_step": figures["cpu_ms_per_step"],
    }
    if json_output:
        emit_json(payload)
        return
    table = Table("envs", "agents", "steps", "device", "threads", "ms/step", "env-steps/s", "agent-steps/s",
                  title=f"World.step on {scenario}", caption=f"thread count from {payload['threads_source']}")
    table.add_row(
        str(payload["envs"]), str(payload["agents"]), str(payload["steps"]), str(payload["device"]),
        str(payload["threads"]),
        f"{payload['step_ms']:.3f}", f"{payload['env_steps_per_s']:,.0f}", f"{payload['agent_steps_per_s']:,.0f}",
    )
    state(ctx).out.print(table)


from ldectl.cli import bench_train as _bench_train  # noqa: E402  (`bench train`, owned by the training side)

_bench_train.register(bench_app)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
