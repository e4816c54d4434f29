"""The classical controllers on the harder scenarios, and what the CBF shield costs.

Table mode (default): for every scenario and formation asked for, runs
``ldectl compare`` (the library call behind it) on the controllers and prints
one row per controller: collision, completion, timeout (deadlock), flight
time and energy, means over the episodes. Fixed scenarios fly ``--episodes``
seeded episodes; random ones (``random-*``) fly ``--episodes`` layouts, as
``--random N --scenario NAME`` does.

    python benchmarks/hard_scenarios.py                                   # everything, diamond-9 and grid-25
    python benchmarks/hard_scenarios.py --scenarios s7 gap-a5 --formations diamond-9 --episodes 20
    python benchmarks/hard_scenarios.py --entries straight apf RUN RUN+cbf --registry DIR

Shield-cost mode: times ``eval --random 100`` of a run (or controller) with
and without ``--shield cbf`` on the same episodes and prints both and their
ratio (process CPU time and wall time):

    python benchmarks/hard_scenarios.py --shield-cost RUN --registry DIR

Threads: one by default (``--threads``). On a shared machine, read the CPU
times: wall times include the other work.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import torch

from ldectl.evaluation.compare import CompareRequest, RunnerBackend, run_compare
from ldectl.evaluation.policies import evaluate_named
from ldectl.store.registry import Registry

HARD = ("dense", "fast", "crossing", "gap", "swap", "random-dense", "random-fast")
SCENARIOS = ("s7", *HARD, "s7-a5", *(f"{name}-a5" for name in HARD))
FORMATIONS = ("diamond-9", "grid-25")
CONTROLLERS = ("straight", "apf", "cbf", "orca")
COLUMNS = (
    ("collision_rate", "collision %", 100.0),
    ("completion_rate", "completion %", 100.0),
    ("timeout_rate", "timeout %", 100.0),
    ("flight_time_s", "flight time s", 1.0),
    ("energy_kj", "energy kJ", 1.0),
)


def table(scenarios: list[str], formations: list[str], entries: list[str], episodes: int, registry: Registry | None,
          device: str) -> list[dict[str, Any]]:
    """One row per (scenario, formation, entry): the means of COLUMNS and the wall time of the comparison."""
    rows = []
    backend = RunnerBackend(registry, device=device)
    for formation in formations:
        for scenario in scenarios:
            random = scenario.startswith("random")
            request = CompareRequest(entries, scenario=scenario, formation=formation, seed=0,
                                     random=episodes if random else None, episodes=None if random else episodes)
            start = time.perf_counter()
            payload = run_compare(request, registry=registry, backend=backend)
            seconds = time.perf_counter() - start
            for entry in payload["entries"]:
                row = {"scenario": scenario, "formation": formation, "entry": entry["label"], "seconds": seconds}
                for key, _, _ in COLUMNS:
                    row[key] = entry["metrics"].get(key, {}).get("mean")
                rows.append(row)
    return rows


def shield_cost(name: str, registry: Registry | None, episodes: int, device: str) -> dict[str, Any]:
    """CPU and wall seconds of ``eval NAME --random episodes`` without and with ``--shield cbf``, and the ratios."""
    out: dict[str, Any] = {"policy": name, "episodes": episodes}
    root = None if registry is None else registry.root
    for shield in (None, "cbf"):
        cpu, wall = time.process_time(), time.perf_counter()
        result = evaluate_named(name, random=episodes, seed=0, device=device, registry=root, shield=shield)
        key = shield or "bare"
        out[key] = {"cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - wall,
                    "collision_rate": result.metrics["collision_rate"]["mean"],
                    "completion_rate": result.metrics["completion_rate"]["mean"]}
    out["cpu_ratio"] = out["cbf"]["cpu_s"] / out["bare"]["cpu_s"]
    out["wall_ratio"] = out["cbf"]["wall_s"] / out["bare"]["wall_s"]
    return out


def _cell(value: float | None, scale: float) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * scale:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--formations", nargs="+", default=list(FORMATIONS))
    parser.add_argument("--entries", nargs="+", default=list(CONTROLLERS), help="controllers, runs, RUN+cbf")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--registry", default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--shield-cost", metavar="RUN", default=None, help="time eval --random N with and without the shield")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    registry = Registry(args.registry) if args.registry else None

    if args.shield_cost:
        cost = shield_cost(args.shield_cost, registry, args.episodes, args.device)
        if args.json:
            print(json.dumps(cost))
            return
        for key in ("bare", "cbf"):
            part = cost[key]
            print(f"{args.shield_cost}{'' if key == 'bare' else '+cbf'}: {part['cpu_s']:.1f} s CPU, {part['wall_s']:.1f} s wall, "
                  f"collision {part['collision_rate']:.3f}, completion {part['completion_rate']:.3f}")
        print(f"shield cost ratio: {cost['cpu_ratio']:.2f}x CPU, {cost['wall_ratio']:.2f}x wall")
        return

    rows = table(args.scenarios, args.formations, args.entries, args.episodes, registry, args.device)
    if args.json:
        print(json.dumps(rows))
        return
    print("| scenario | formation | entry | " + " | ".join(title for _, title, _ in COLUMNS) + " |")
    print("| --- | --- | --- | " + " | ".join("---:" for _ in COLUMNS) + " |")
    for row in rows:
        cells = " | ".join(_cell(row[key], scale) for key, _, scale in COLUMNS)
        print(f"| {row['scenario']} | {row['formation']} | {row['entry']} | {cells} |")


if __name__ == "__main__":
    main()
