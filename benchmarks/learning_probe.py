"""Train an experiment for a fixed wall-clock time and print its held-out evaluations as they come.

A probe for comparing learning settings side by side without a registry:

    python benchmarks/learning_probe.py --spec '{"scenario": {"kind": "fixed", "obstacles": []}}' --seconds 400
    python benchmarks/learning_probe.py --spec '{"algorithm": {"kind": "lde-maddpg", "target_noise": 0.0}}'

``--spec`` is a JSON object of ExperimentSpec fields over the defaults (the
same keys as an experiment YAML file). Nothing is written; one line per
held-out evaluation goes to stdout, and at the end a summary of one extra
rollout of the deterministic policy (final distances to the slots and speeds).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from ldectl.sim.world import World
from ldectl.specs.experiment import ExperimentSpec
from ldectl.training.run import loop_for

QUANTILES = torch.tensor([0.1, 0.5, 0.9])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default="{}", help="JSON object of ExperimentSpec fields over the defaults")
    parser.add_argument("--seconds", type=float, default=600.0, help="stop after this much wall time (or at the budget)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--rollout-seed", type=int, default=5_000_000, help="first episode seed of the closing rollout")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    spec = ExperimentSpec.model_validate(json.loads(args.spec))
    trainer = loop_for(spec)(spec)  # the learner's own training loop
    trainer.begin()
    start, seen = time.perf_counter(), 0
    while not trainer.budget_spent() and time.perf_counter() - start < args.seconds:
        trainer.iteration()
        for record in trainer.records[seen:]:
            if record["kind"] == "eval":
                print(
                    f"{time.perf_counter() - start:7.0f} s  frames {record['frames']:>8}  updates {record['updates']:>6}  "
                    f"completion {record['completion_rate']:.3f}  collision {record['collision_rate']:.3f}  "
                    f"formation error {record['formation_error_m']:.1f} m",
                    flush=True,
                )
        seen = len(trainer.records)

    envs = 16
    world = World(trainer.scenario, trainer.formation, envs)
    obs = world.reset(torch.arange(envs) + args.rollout_seed)
    with torch.no_grad():
        for _ in range(world.max_steps):
            obs = world.step(trainer.algo.policy(obs)).obs
    distance = (world.positions - world.slot_targets).norm(dim=-1).flatten()
    speed = world.velocities.norm(dim=-1).flatten()
    print("final distance to slot, 10/50/90 %:", [round(v, 2) for v in torch.quantile(distance, QUANTILES).tolist()])
    print("final speed, 10/50/90 %:", [round(v, 2) for v in torch.quantile(speed, QUANTILES).tolist()])
    print(f"arrived {world.arrived.float().mean().item():.3f}  collided {world.collided.float().mean().item():.3f}")


if __name__ == "__main__":
    main()
