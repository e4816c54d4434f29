"""Seed groups: frames per second of the training loop for 1, 2, … K seeds in one process, in total and per seed.

    python benchmarks/bench_seeds.py                        # the default experiment, 1 and 5 seeds
    python benchmarks/bench_seeds.py --seeds 1 2 5 --frames 3200 --json

Each figure is the loop at the experiment's update ratio after a warm-up
(no evaluations or checkpoints), as ``ldectl bench train --seeds K`` times it.
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    from ldectl.sim.threads import prepare_process
    from ldectl.specs.resolve import TrainOverrides, resolve_experiment
    from ldectl.training.bench import time_loop

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 5])
    parser.add_argument("--frames", type=int, default=1920, help="timed frames per seed")
    parser.add_argument("--algo", default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    choice = prepare_process(args.threads)
    spec = resolve_experiment(None, TrainOverrides(algo=args.algo))
    rows = [time_loop(spec, args.frames, seeds=k) for k in args.seeds]
    base = rows[0]["seconds"] / rows[0]["frames"] * rows[0]["seeds"]  # seconds per frame of one seed
    for row in rows:
        row["wall_vs_first"] = row["seconds"] / row["frames"] * row["seeds"] / base
    if args.json:
        print(json.dumps({"schema_version": 1, "threads": choice.count, "rows": rows}))
    else:
        for row in rows:
            print(f"{row['seeds']:>2} seeds: {row['frames_per_s']:8.1f} frames/s, {row['per_seed_frames_per_s']:8.1f} "
                  f"per seed; the same frames per seed take {row['wall_vs_first']:.2f}x the wall time of the first row")
    return 0


if __name__ == "__main__":
    sys.exit(main())
