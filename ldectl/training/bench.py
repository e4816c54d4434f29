"""Throughput of the whole training loop: frames and updates per second, and the cost of one update.

Three figures, each timed after a short warm-up and with evaluation and
checkpoints switched off:

- the loop at the experiment's own update ratio (``updates_per_step``);
- the loop at a given ratio, ``updates`` gradient steps per ``per_frames``
  frames (BenchMARL's off-policy reference is 100 updates of batch 512 per
  6,000 frames);
- one update alone at the experiment's batch size, on a replay buffer filled
  with real transitions.

The replay buffer is pre-filled with one batch of uniform random actions
before timing, so every timed iteration pays for its updates. Each learner
is timed in its own training loop (the registry's ``loop``); a loop only
needs ``replay``, ``can_sample()`` and ``sample_batch()`` besides the lifecycle.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.training.lifecycle import TrainingLoop
from ldectl.training.run import loop_for

WARMUP_ITERATIONS = 3  # untimed loop iterations before each measurement (ours)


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


def _loop(spec: ExperimentSpec, updates_per_step: float | None, device: str | None) -> Any:
    """The spec's own training loop, set up for timing (a replay-based loop: see the module docstring)."""
    trainer: TrainingLoop = loop_for(spec)(_bench_spec(spec, updates_per_step), device=device)
    trainer.begin()
    return trainer


def _prefill(trainer: Any) -> None:
    """Fill the buffer with at least one minibatch of uniform random transitions (untimed)."""
    saved = trainer.spec.training.warmup_steps
    trainer.spec.training.warmup_steps = 10**12  # uniform actions, no updates
    while not trainer.can_sample():
        trainer.iteration()
    trainer.spec.training.warmup_steps = saved


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_loop(
    spec: ExperimentSpec, frames: int, *, updates_per_step: float | None = None, device: str | None = None
) -> dict[str, Any]:
    """Run the training loop for at least ``frames`` frames; frames and updates per second."""
    trainer = _loop(spec, updates_per_step, device)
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
    trainer = _loop(spec, None, device)
    _prefill(trainer)
    batch = spec.algorithm.batch_size
    sample = trainer.sample_batch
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
    update_repeats: int = 10,
    device: str | None = None,
) -> dict[str, Any]:
    """All three figures for ``spec`` (the default experiment unless given otherwise)."""
    if frames < 1 or updates < 1 or per_frames < 1 or update_repeats < 1:
        raise ValueError("frames, updates, per_frames and update_repeats must all be at least 1")
    ratio = updates * spec.training.num_envs / per_frames  # updates per batched step
    default = time_loop(spec, frames, device=device)
    at_ratio = time_loop(spec, frames, updates_per_step=ratio, device=device)
    at_ratio |= {"updates_per_frames": [updates, per_frames]}
    update = time_update(spec, update_repeats, device=device)
    probe = loop_for(spec)(_bench_spec(spec, None), device=device)
    return {
        "algo": spec.algorithm.kind,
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
