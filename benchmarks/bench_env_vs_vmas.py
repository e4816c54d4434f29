"""Simulator throughput: ldectl's batched World next to VMAS's `navigation` scenario.

Both run B environments of N agents on the same device with random actions and
no policy; each figure is timed after a short warm-up and finished environments
are not reset (stepping them costs the same). ldectl steps everything a training
loop pays for (dynamics, obstacle motion, observation, reward, docs/metrics.md metric
accumulators); VMAS steps its physics engine, lidar and rewards.

    python benchmarks/bench_env_vs_vmas.py                      # 64x10, 1024x10, 4096x10 on the CPU
    python benchmarks/bench_env_vs_vmas.py --sizes 256x10 --steps 50 --repeats 3 --json
    python benchmarks/bench_env_vs_vmas.py --vmas-python /tmp/vmas-venv/bin/python --repeats 5

VMAS is optional (``pip install vmas``; it is not an ldectl dependency): without
it only ldectl's rows are printed. With ``--vmas-python`` VMAS runs in that
interpreter (a separate virtual environment), one timing at a time, taking
turns with ldectl's in the same run; each simulator keeps its fastest of
``--repeats`` and both use the same intra-op thread count. Every row then
also gives ldectl's speed-up over VMAS at that size.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import torch

DEFAULT_SIZES = ("64x10", "1024x10", "4096x10")


def bench_vmas(
    num_envs: int, num_agents: int, steps: int, device: str, repeats: int = 1, warmup: int = 5, seed: int = 0
) -> dict | None:
    """Steps/s of VMAS ``navigation`` (lidar on, agent collisions on), best of ``repeats``; None without vmas."""
    try:
        import vmas
    except ImportError:
        return None
    env = vmas.make_env("navigation", num_envs=num_envs, device=device, continuous_actions=True, seed=seed,
                        n_agents=num_agents)
    env.reset()
    gen = torch.Generator(device="cpu").manual_seed(seed)
    actions = []
    for agent in env.agents:
        u = float(agent.u_range)
        actions.append(((torch.rand(num_envs, env.get_agent_action_size(agent), generator=gen) * 2 - 1) * u).to(device))
    for _ in range(warmup):
        env.step(actions)
    seconds = math.inf
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        for _ in range(steps):
            env.step(actions)
        _sync(device)
        seconds = min(seconds, time.perf_counter() - start)
    env_steps = num_envs * steps / seconds
    return {"simulator": f"vmas {vmas.__version__} navigation", "envs": num_envs, "agents": num_agents, "steps": steps,
            "device": device, "seconds": seconds, "step_ms": 1000.0 * seconds / steps,
            "env_steps_per_s": env_steps, "agent_steps_per_s": env_steps * num_agents}


def bench_ldectl(num_envs: int, num_agents: int, steps: int, device: str, scenario: str, repeats: int = 1) -> dict:
    """Steps/s of ldectl's World on ``scenario`` (a grid formation of ``num_agents``), best of ``repeats``."""
    from ldectl.sim.bench import bench_env

    r = min((bench_env(num_envs, num_agents, steps, device, scenario, warmup=5) for _ in range(repeats)),
            key=lambda figures: figures["seconds"])
    return {"simulator": f"ldectl World ({scenario})", "envs": r["num_envs"], "agents": r["num_agents"], "steps": steps,
            "device": r["device"], "seconds": r["seconds"], "step_ms": r["step_ms"],
            "env_steps_per_s": r["env_steps_per_s"], "agent_steps_per_s": r["agent_steps_per_s"]}


def vmas_elsewhere(python: str, num_envs: int, num_agents: int, steps: int, device: str, threads: int) -> dict | None:
    """One VMAS timing in another interpreter (``python`` has vmas and torch; not ldectl)."""
    command = [python, __file__, "--vmas-only", "--sizes", f"{num_envs}x{num_agents}", "--steps", str(steps),
               "--device", device, "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"VMAS run failed: {done.stderr.strip()[-500:]}")
    rows = json.loads(done.stdout)["rows"]
    return rows[0] if rows else None


def _sync(device: str) -> None:
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def _size(text: str) -> tuple[int, int]:
    envs, _, agents = text.lower().partition("x")
    try:
        return int(envs), int(agents)
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r} must look like 1024x10 (envs x agents)") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", type=_size, default=[_size(s) for s in DEFAULT_SIZES],
                        help="envs x agents, e.g. 64x10 1024x10 (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=50, help="timed steps per size (default: 50)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="time each size this many times and keep the fastest (default: 1; use 3+ on a busy machine)")
    parser.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    parser.add_argument("--scenario", default="s3", help="ldectl scenario (default: s3, three spheres)")
    parser.add_argument("--no-vmas", action="store_true", help="time ldectl only")
    parser.add_argument("--vmas-python", default=None, help="interpreter with vmas installed (a separate venv)")
    parser.add_argument("--vmas-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)

    rows = []
    if args.vmas_only:  # the child side of --vmas-python: VMAS alone, no ldectl import
        rows = [r for envs, agents in args.sizes if (r := bench_vmas(envs, agents, args.steps, args.device)) is not None]
        print(json.dumps({"schema_version": 1, "threads": torch.get_num_threads(), "rows": rows}))
        return 0
    from ldectl.sim.threads import prepare_process

    prepare_process(None)  # the thread policy and allocator of every ldectl command
    threads = torch.get_num_threads()
    for envs, agents in args.sizes:
        ours: dict | None = None
        theirs: dict | None = None
        for _ in range(args.repeats):  # taking turns, each keeps its fastest
            r = bench_ldectl(envs, agents, args.steps, args.device, args.scenario)
            ours = r if ours is None or r["seconds"] < ours["seconds"] else ours
            if args.no_vmas:
                continue
            v = (vmas_elsewhere(args.vmas_python, envs, agents, args.steps, args.device, threads) if args.vmas_python
                 else bench_vmas(envs, agents, args.steps, args.device))
            if v is not None and (theirs is None or v["seconds"] < theirs["seconds"]):
                theirs = v
        assert ours is not None
        if theirs is not None:
            ours["speedup_vs_vmas"] = theirs["step_ms"] / ours["step_ms"]
        rows += [ours] + ([theirs] if theirs is not None else [])
        if not args.json:
            for row in [ours] + ([theirs] if theirs is not None else []):
                ratio = f"  {row['speedup_vs_vmas']:.1f}x VMAS" if "speedup_vs_vmas" in row else ""
                print(f"{row['simulator']:<32} {row['envs']:>6} x {row['agents']:<3} {row['device']:<5} "
                      f"{row['step_ms']:9.2f} ms/step {row['env_steps_per_s']:>12,.0f} env-steps/s "
                      f"{row['agent_steps_per_s']:>14,.0f} agent-steps/s{ratio}", flush=True)
    if args.json:
        print(json.dumps({"schema_version": 1, "threads": threads, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
