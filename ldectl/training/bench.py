"""Throughput of the whole training loop: frames and updates per second, and the cost of one update.

Off-policy learners (the MADDPG family) get three figures, each timed after
a short warm-up and with evaluation and checkpoints switched off:

- the loop at the experiment's own update ratio (``updates_per_step``);
- the loop at a given ratio, ``updates`` gradient steps per ``per_frames``
  frames (BenchMARL's off-policy reference is 100 updates of batch 512 per
  6,000 frames);
- one update alone at the experiment's batch size, on a replay buffer filled
  with real transitions.

The replay buffer is pre-filled with one batch of uniform random actions
before timing, so every timed iteration pays for its updates.

On-policy learners (MAPPO, IPPO, TarMAC, COMA) collect a rollout and then
learn from it, so their figures are: the loop (rollouts and their updates),
the rollouts alone, and one rollout's update (all its epochs and
minibatches) with the cost of one of its gradient steps.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from ldectl.algos.registry import algorithm_entry
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.training.offpolicy import OffPolicyTrainer
from ldectl.training.onpolicy import OnPolicyTrainer

WARMUP_ITERATIONS = 3  # untimed loop iterations before each measurement (ours)
OFF_POLICY_REPEATS = 10  # timed single updates by default (ours)
ON_POLICY_REPEATS = 2  # timed rollout updates by default: each is tens of gradient steps (ours)


def _bench_spec(spec: ExperimentSpec, updates_per_step: float | None) -> ExperimentSpec:
    training = spec.training.model_copy(
        update={
            "warmup_steps": 0,
            "eval_every": 10**12,
            "checkpoint_every": 10**12,
            "log_every": 10**12,
            **({"updates_per_step": updates_per_step} if updates_per_step is not None else {}),
        }
    )
    return spec.model_copy(update={"training": training, "budget": BudgetSpec(steps=10**12)})


def _prefill(trainer: OffPolicyTrainer) -> None:
    """Fill the buffer with at least one minibatch of uniform random transitions (untimed)."""
    batch = trainer.spec.algorithm.batch_size
    saved = trainer.spec.training.warmup_steps
    trainer.spec.training.warmup_steps = 10**12  # uniform actions, no updates
    while len(trainer.replay) < batch:
        trainer.iteration()
    trainer.spec.training.warmup_steps = saved


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_loop(
    spec: ExperimentSpec, frames: int, *, updates_per_step: float | None = None, device: str | None = None
) -> dict[str, Any]:
    """Run the training loop for at least ``frames`` frames; frames and updates per second."""
    trainer = OffPolicyTrainer(_bench_spec(spec, updates_per_step), device=device)
    trainer.begin()
    _prefill(trainer)
    for _ in range(WARMUP_ITERATIONS):
        trainer.iteration()
    c = trainer.counters
    frames0, updates0 = c.frames, c.updates
    _sync(trainer.device)
    start = time.perf_counter()
    while c.frames - frames0 < frames:
        trainer.iteration()
    _sync(trainer.device)
    seconds = time.perf_counter() - start
    done_frames, done_updates = c.frames - frames0, c.updates - updates0
    return {
        "updates_per_step": trainer.spec.training.updates_per_step,
        "updates_per_frame": trainer.spec.training.updates_per_step / trainer.spec.training.num_envs,
        "frames": done_frames,
        "updates": done_updates,
        "seconds": seconds,
        "frames_per_s": done_frames / seconds,
        "updates_per_s": done_updates / seconds,
    }


def time_update(spec: ExperimentSpec, repeats: int, *, device: str | None = None) -> dict[str, Any]:
    """Milliseconds of one update at the spec's batch size (mean over ``repeats``)."""
    trainer = OffPolicyTrainer(_bench_spec(spec, None), device=device)
    trainer.begin()
    _prefill(trainer)
    batch = spec.algorithm.batch_size
    sample = lambda: trainer.replay.sample(batch, trainer.generators["replay"])  # noqa: E731
    trainer.algo.update(sample())
    _sync(trainer.device)
    start = time.perf_counter()
    for _ in range(repeats):
        trainer.algo.update(sample())
    _sync(trainer.device)
    update_s = (time.perf_counter() - start) / repeats
    start = time.perf_counter()
    for _ in range(repeats):
        sample()
    _sync(trainer.device)
    sample_s = (time.perf_counter() - start) / repeats
    return {"batch_size": batch, "num_agents": trainer.world.num_agents, "update_ms": 1000 * update_s,
            "sample_ms": 1000 * sample_s, "repeats": repeats}


def bench_train(
    spec: ExperimentSpec,
    *,
    frames: int = 6_000,
    updates: int = 100,
    per_frames: int = 6_000,
    update_repeats: int | None = None,
    device: str | None = None,
) -> dict[str, Any]:
    """All three figures for ``spec`` (the default experiment unless given otherwise); ``update_repeats``
    defaults to 10 single updates, or 2 rollout updates for an on-policy learner."""
    on_policy = algorithm_entry(spec.algorithm.kind).loop == "on-policy"
    if update_repeats is None:
        update_repeats = ON_POLICY_REPEATS if on_policy else OFF_POLICY_REPEATS
    if frames < 1 or updates < 1 or per_frames < 1 or update_repeats < 1:
        raise ValueError("frames, updates, per_frames and update_repeats must all be at least 1")
    if on_policy:
        return bench_on_policy(spec, frames=frames, update_repeats=update_repeats, device=device)
    ratio = updates * spec.training.num_envs / per_frames  # updates per batched step
    default = time_loop(spec, frames, device=device)
    at_ratio = time_loop(spec, frames, updates_per_step=ratio, device=device)
    at_ratio |= {"updates_per_frames": [updates, per_frames]}
    update = time_update(spec, update_repeats, device=device)
    probe = OffPolicyTrainer(_bench_spec(spec, None), device=device)
    return {
        "algo": spec.algorithm.kind,
        "loop": "off-policy",
        "scenario": getattr(probe.scenario, "name", None) or "inline",
        "formation": getattr(probe.formation, "name", None) or "inline",
        "num_envs": spec.training.num_envs,
        "num_agents": probe.world.num_agents,
        "batch_size": spec.algorithm.batch_size,
        "device": str(probe.device),
        "threads": torch.get_num_threads(),
        "default_ratio": default,
        "given_ratio": at_ratio,
        "update": update,
    }


# ---------------------------------------------------------------------- on-policy


def bench_on_policy(spec: ExperimentSpec, *, frames: int, update_repeats: int, device: str | None = None) -> dict[str, Any]:
    """The on-policy figures: whole iterations (at least ``frames`` frames, after one untimed iteration),
    rollouts alone, and ``update_repeats`` updates of one rollout."""
    trainer = OnPolicyTrainer(_bench_spec(spec, None), device=device)
    trainer.begin()
    trainer.iteration()  # warm-up
    c = trainer.counters
    frames0, updates0 = c.frames, c.updates
    _sync(trainer.device)
    start = time.perf_counter()
    while c.frames - frames0 < frames:
        trainer.iteration()
    _sync(trainer.device)
    seconds = time.perf_counter() - start
    done_frames, done_updates = c.frames - frames0, c.updates - updates0
    loop = {"frames": done_frames, "updates": done_updates, "seconds": seconds, "frames_per_s": done_frames / seconds,
            "updates_per_s": done_updates / seconds, "updates_per_frame": done_updates / done_frames}

    start = time.perf_counter()
    rollout = trainer.collect()
    _sync(trainer.device)
    collect_s = time.perf_counter() - start
    rollout_frames = rollout.steps * rollout.num_envs
    collect = {"frames": rollout_frames, "seconds": collect_s, "frames_per_s": rollout_frames / collect_s,
               "updates_per_s": 0.0, "updates_per_frame": 0.0}

    steps = 0
    start = time.perf_counter()
    for _ in range(update_repeats):
        before = trainer.algo.updates
        trainer.algo.update(rollout, trainer.generators["minibatch"])
        steps += trainer.algo.updates - before
    _sync(trainer.device)
    update_s = (time.perf_counter() - start) / update_repeats
    algo = spec.algorithm
    minibatch = -(-rollout.steps * rollout.num_envs // algo.minibatches)  # environment steps per minibatch
    return {
        "algo": algo.kind,
        "loop": "on-policy",
        "scenario": getattr(trainer.scenario, "name", None) or "inline",
        "formation": getattr(trainer.formation, "name", None) or "inline",
        "num_envs": spec.training.num_envs,
        "num_agents": trainer.world.num_agents,
        "batch_size": minibatch,
        "rollout_steps": algo.rollout_steps,
        "device": str(trainer.device),
        "threads": torch.get_num_threads(),
        "default_ratio": loop,
        "collect": collect,
        "update": {"batch_size": minibatch, "num_agents": trainer.world.num_agents, "update_ms": 1000 * update_s,
                   "gradient_steps": steps // update_repeats, "step_ms": 1000 * update_s * update_repeats / max(steps, 1),
                   "repeats": update_repeats},
    }
