"""Training: the run lifecycle, the off-policy loop, the replay buffer, exploration schedules and the bench.

Glossary (the words every schedule and log record uses):

- **frame**: one environment step of one environment slot. A batched world
  step advances all B = ``num_envs`` slots, so it is B frames. Budgets
  (``--steps``), warm-up, noise decay, ``eval_every``, ``checkpoint_every``
  and ``log_every`` count frames.
- **env step**: one call of ``World.step``, i.e. B frames at once.
- **episode**: one slot from its reset until it is done (all drones held
  their slots) or truncated (T_max). Slots finish at different times and are
  reset on their own with fresh training seeds, so episodes overlap.
- **update**: one gradient step of the learner on one batch of data (for
  the off-policy loop: critics, actor and soft target update on one
  minibatch sampled from the replay buffer; for the on-policy loop: one
  minibatch step of a rollout's update, actor and critic together for PPO).
- **rollout**: the on-policy loop's T = ``algorithm.rollout_steps`` batched
  steps of every environment (T·B frames), learnt from once and discarded.
- **eval**: a held-out evaluation of the current policy without exploration
  on ``eval_episodes`` episodes with seeds ``eval_seed + i``, run as one
  batch by :func:`ldectl.evaluation.runner.evaluate`. Its **score** is
  ``completion_rate − collision_rate`` (means over the episodes); the
  checkpoint with the highest score so far is ``best``, the newest ``last``.
- **exact resume**: a checkpoint holds the learner (networks, targets,
  optimiser state), every RNG state, the counters and the world's tape (each
  slot's episode seed and the actions it has flown since its reset), so a
  resumed run continues bit for bit as if it had never stopped.

Modules:

- ``lifecycle``: :class:`~ldectl.training.lifecycle.TrainingLoop`, what every
  loop shares (world, learner, counters, evaluations, checkpoints, resume).
- ``offpolicy``: :class:`~ldectl.training.offpolicy.OffPolicyTrainer`, the
  loop of the MADDPG family (replay, warm-up, noise, update ratio).
- ``onpolicy``: :class:`~ldectl.training.onpolicy.OnPolicyTrainer`, the loop
  of MAPPO, IPPO, TarMAC and COMA (rollouts of T batched steps, one update
  each, checkpoints at rollout boundaries).
- ``run``: :func:`~ldectl.training.run.train`, a run from start to end in a
  registry, and ``LOOPS``, the loop each learner's registry entry names.
- ``replay`` and ``replay_store``: the batched ring buffer of joint
  transitions, and its write-once segments on disk.
- ``world_tape``: what rebuilds the batched world on resume.
- ``seeds``: the random streams drawn from the experiment seed.
- ``exploration``: the decaying Gaussian noise schedule and warm-up actions.
- ``bench``: frames and updates per second of the whole loop.

Names are imported lazily, so importing the package does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "OffPolicyTrainer": "ldectl.training.offpolicy",
    "OnPolicyTrainer": "ldectl.training.onpolicy",
    "TrainingLoop": "ldectl.training.lifecycle",
    "TrainResult": "ldectl.training.run",
    "LOOPS": "ldectl.training.run",
    "train": "ldectl.training.run",
    "ReplayBuffer": "ldectl.training.replay",
    "NoiseSchedule": "ldectl.training.exploration",
    "bench_train": "ldectl.training.bench",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ldectl.training' has no attribute {name!r}")
