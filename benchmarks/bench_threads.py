"""The thread policy beside a busy process: a World step on one thread, with the policy's count, and with all cores.

Starts one busy process (a Python loop) for the measurement, then times
``ldectl bench env`` three ways in fresh processes, taking turns for
``--repeats`` rounds and keeping each one's fastest:

    python benchmarks/bench_threads.py                      # 1024x10, 100 steps, 3 rounds
    python benchmarks/bench_threads.py --envs 4096 --repeats 5 --json

The policy's count is what a command picks with no --threads, LDECTL_THREADS,
OMP_NUM_THREADS or SLURM_CPUS_PER_TASK set (they are removed for the runs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys


def one(envs: int, agents: int, steps: int, threads: int | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("LDECTL_THREADS", "OMP_NUM_THREADS", "SLURM_CPUS_PER_TASK")}
    command = [sys.executable, "-m", "ldectl.cli.main", "bench", "env", "--envs", str(envs), "--agents", str(agents),
               "--steps", str(steps), "--json"] + (["--threads", str(threads)] if threads else [])
    done = subprocess.run(command, capture_output=True, text=True, env=env, check=True)
    return json.loads(done.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--agents", type=int, default=10)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        best: dict[str, dict] = {}
        for _ in range(args.repeats):
            for label, threads in (("one thread", 1), ("policy", None), (f"{cores} threads", cores)):
                r = one(args.envs, args.agents, args.steps, threads)
                if label not in best or r["step_ms"] < best[label]["step_ms"]:
                    best[label] = r
    finally:
        busy.kill()
        busy.wait()
    base = best["one thread"]["step_ms"]
    rows = [{"run": label, "threads": r["threads"], "threads_source": r["threads_source"], "step_ms": r["step_ms"],
             "vs_one_thread": r["step_ms"] / base} for label, r in best.items()]
    if args.json:
        print(json.dumps({"schema_version": 1, "envs": args.envs, "agents": args.agents, "rows": rows}))
    else:
        for row in rows:
            print(f"{row['run']:<12} {row['threads']:>2} threads ({row['threads_source']:<9}) "
                  f"{row['step_ms']:9.2f} ms/step  {row['vs_one_thread']:5.2f}x one thread")
    return 0


if __name__ == "__main__":
    sys.exit(main())
