"""Held-out curves per swarm size of a run trained on a formation mix (docs/swarm-sizes.md).

Reads the run's metrics.jsonl: the `eval` records (the distribution trained on) and the `held_out` records (one per
held-out formation), prints one row per eval, and with --out draws completion and collision against frames, one line
per formation.

    python benchmarks/swarm_sizes/held_out_curves.py REGISTRY/runs/RUN_ID [--out curves.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def curves(run_dir: Path) -> dict[str, list[dict]]:
    """Records by series: "mix (trained)" for `eval`, the formation name for `held_out`."""
    out: dict[str, list[dict]] = {}
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("kind") == "eval":
            out.setdefault("mix (trained)", []).append(record)
        elif record.get("kind") == "held_out":
            out.setdefault(f"{record['formation']} (N={record['num_agents']}, held out)", []).append(record)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    series = curves(args.run_dir)
    print(f"{'series':34} {'frames':>8} {'completion':>10} {'collision':>9} {'timeout':>8}")
    for name, records in series.items():
        for r in records:
            print(f"{name:34} {r['frames']:>8} {r['completion_rate']:>10.3f} {r['collision_rate']:>9.3f} {r['timeout_rate']:>8.3f}")
    if args.out is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, metric in zip(axes, ("completion_rate", "collision_rate"), strict=True):
        for name, records in series.items():
            ax.plot([r["frames"] for r in records], [100 * r[metric] for r in records], marker="o", label=name)
        ax.set_title(metric.replace("_", " ") + " (%)")
        ax.set_xlabel("frames")
    axes[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
