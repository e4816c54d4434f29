"""Throughput of the batched world: how many drone-steps per second a full ``World.step`` makes.

A step here is everything a training loop pays for: dynamics, obstacle motion,
observation, reward and metrics. Actions come from one fixed random tensor
(no policy cost); warm-up steps are excluded; finished environments are not
reset (stepping them costs the same). Besides wall-clock rates the result
gives the process CPU time per step, which is the steadier figure on a shared
machine (with several threads it adds up every thread's time).
"""

from __future__ import annotations

import time

import torch

from ldectl.specs import load_scenario
from ldectl.specs.formation import FormationSpec, GridFormation

WARMUP_STEPS = 10


def bench_env(
    num_envs: int,
    num_agents: int,
    steps: int,
    device: str | torch.device = "cpu",
    scenario: str = "s3",
    formation: FormationSpec | None = None,
    *,
    warmup: int = WARMUP_STEPS,
    seed: int = 0,
) -> dict[str, float | int | str]:
    """Time ``steps`` steps of ``num_envs`` environments of ``num_agents`` drones (a grid formation unless given)."""
    from ldectl.sim.world import World

    if steps < 1:
        raise ValueError(f"steps {steps} must be at least 1")
    spec = load_scenario(scenario)
    form = formation if formation is not None else GridFormation(kind="grid", count=num_agents)
    world = World(spec, form, num_envs, device=device)
    world.reset(list(range(seed, seed + num_envs)))
    gen = torch.Generator().manual_seed(seed)
    v_max = spec.drone.v_max
    actions = ((torch.rand(num_envs, world.num_agents, world.action_dims, generator=gen) * 2 - 1) * v_max).to(world.device)
    for _ in range(warmup):
        world.step(actions)
    _sync(world.device)
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(steps):
        world.step(actions)
    _sync(world.device)
    seconds = time.perf_counter() - start
    cpu_seconds = time.process_time() - cpu_start
    env_steps = num_envs * steps / seconds
    return {
        "scenario": scenario,
        "num_envs": num_envs,
        "num_agents": world.num_agents,
        "steps": steps,
        "device": str(world.device),
        "threads": torch.get_num_threads(),
        "seconds": seconds,
        "step_ms": 1000.0 * seconds / steps,
        "cpu_ms_per_step": 1000.0 * cpu_seconds / steps,
        "env_steps_per_s": env_steps,
        "agent_steps_per_s": env_steps * world.num_agents,
    }


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main(argv: list[str] | None = None) -> None:
    """``python -m ldectl.sim.bench [--threads T] [--envs 64,1024,4096] [--agents 10] [--steps 200] [--scenario s3]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ldectl.sim.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    parser.add_argument("--envs", default="64,1024,4096", help="comma-separated batch sizes")
    parser.add_argument("--agents", type=int, default=10)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--scenario", default="s3")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    for b in (int(x) for x in args.envs.split(",")):
        r = bench_env(b, args.agents, args.steps, args.device, scenario=args.scenario)
        print(
            f"B={b:5d} N={r['num_agents']} threads={r['threads']}: {r['step_ms']:.3f} ms/step wall, "
            f"{r['cpu_ms_per_step']:.3f} ms CPU, {r['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s",
            flush=True,
        )


if __name__ == "__main__":
    main()
