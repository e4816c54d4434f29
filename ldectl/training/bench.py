"""Throughput of the whole training loop: frames and updates per second, and the cost of one update.

Off-policy learners (the MADDPG family) get three figures, each timed after
a short warm-up and with evaluation and checkpoints switched off:

- the loop at the experiment's own update ratio (``updates_per_step``);
- the loop at a given ratio, ``updates`` gradient steps per ``per_frames``
  frames (BenchMARL's off-policy reference is 100 updates of batch 512 per
  6,000 frames);
- with ``seeds`` K > 1, the loop of a seed group of K members at the
  experiment's ratio (:mod:`ldectl.training.group`): frames per second over
  all members, and per seed;
- one update alone at the experiment's batch size, on a replay buffer filled
  with real transitions, split into its parts (:func:`update_split`), with
  the matrix products' floating-point work counted by the profiler and the
  rate a plain 4608×256×256 sgemm reaches in the same process beside it.

The replay buffer is pre-filled with one batch of uniform random actions
before timing, so every timed iteration pays for its updates. Each
replay-based learner is timed in its own training loop (the registry's
``loop``: off-policy or value-based); the parts of one update are the MADDPG
family's only.

On-policy learners (MAPPO, IPPO, TarMAC, COMA) collect a rollout and then
learn from it, so their figures are: the loop (rollouts and their updates),
the rollouts alone, and one rollout's update (all its epochs and
minibatches) with the cost of one of its gradient steps.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import torch

from ldectl.algos.learner import Batch
from ldectl.algos.registry import algorithm_entry
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.training.lifecycle import TrainingLoop
from ldectl.training.offpolicy_group import OffPolicyGroup
from ldectl.training.onpolicy import OnPolicyTrainer
from ldectl.training.run import loop_for

WARMUP_ITERATIONS = 3  # untimed loop iterations before each measurement (ours)
SGEMM_SHAPE = (4608, 256, 256)  # rows × inner × columns of the reference product: a batch-512 layer of 9 drones
_MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")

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


def _prefill(trainer: Any) -> None:
    """Fill the buffer(s) with at least one minibatch of uniform random transitions (untimed)."""
    members: list[Any] = getattr(trainer, "members", [trainer])
    for m in members:
        m.spec.training.warmup_steps = 10**12  # uniform actions, no updates
    while not members[0].can_sample():
        trainer.iteration()
    for m in members:
        m.spec.training.warmup_steps = 0


def _capacity(spec: ExperimentSpec, frames: int) -> int:
    """Replay slots a measurement can fill (the buffer is preallocated: an unbounded bench would reserve gigabytes)."""
    b = spec.training.num_envs
    return min(spec.algorithm.buffer_size, frames + (WARMUP_ITERATIONS + 2) * b + 2 * spec.algorithm.batch_size)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_loop(
    spec: ExperimentSpec, frames: int, *, updates_per_step: float | None = None, device: str | None = None,
    seeds: int = 1,
) -> dict[str, Any]:
    """Run the training loop (a group of ``seeds`` members when above 1) for at least ``frames`` frames per
    member; frames and updates per second, over all members and per seed."""
    bench = _bench_spec(spec, updates_per_step)
    capacity = _capacity(spec, frames)
    trainer: Any = (
        OffPolicyGroup([bench.model_copy(update={"seed": s}) for s in range(seeds)], device=device,
                       member_options=[{"replay_capacity": capacity}] * seeds)
        if seeds > 1 else loop_for(spec)(bench, device=device, replay_capacity=capacity)
    )
    trainer.begin()
    _prefill(trainer)
    for _ in range(WARMUP_ITERATIONS):
        trainer.iteration()
    lead: TrainingLoop = getattr(trainer, "members", [trainer])[0]
    c = lead.counters
    frames0, updates0 = c.frames, c.updates
    _sync(trainer.device)
    start = time.perf_counter()
    while c.frames - frames0 < frames:
        trainer.iteration()
    _sync(trainer.device)
    seconds = time.perf_counter() - start
    done_frames, done_updates = (c.frames - frames0) * seeds, (c.updates - updates0) * seeds
    t = lead.spec.training
    return {
        "seeds": seeds,
        "updates_per_step": t.updates_per_step,
        "updates_per_frame": t.updates_per_step / t.num_envs,
        "frames": done_frames,
        "updates": done_updates,
        "seconds": seconds,
        "frames_per_s": done_frames / seconds,
        "per_seed_frames_per_s": done_frames / seconds / seeds,
        "updates_per_s": done_updates / seconds,
    }


def _best_ms(fn: Callable[[], Any], repeats: int, device: torch.device) -> float:
    """The fastest of ``repeats`` timings of ``fn`` in ms (the least disturbed on a shared machine)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return 1000.0 * best


def update_split(learner: Any, batch: Batch, repeats: int, device: torch.device) -> dict[str, float]:
    """Milliseconds of an update's parts on ``batch`` (member dimension first), each timed alone (fastest of
    ``repeats``); they add up to about one update, not exactly (each part also rebuilds what it reads).

    - ``encoder``: the target encoder on o′ and the online encoder on o, forward and backward;
    - ``critics``: the target critics on o′ and the critics' forward and backward on fixed embeddings;
    - ``actor``: the actor and the critics it is scored by, forward and backward to the actor's weights;
    - ``optimiser``: gradient clipping, both Adam steps and the soft target update.
    """
    nets = learner.nets
    encoder = nets["policy"].encoder if learner.shared_encoder else nets["critic_encoder"]
    target_encoder = nets["target_policy"].encoder if learner.shared_encoder else nets["target_critic_encoder"]
    critics = [nets["global_critic"]] + ([nets["local_critic"]] if nets.get("local_critic") is not None else [])
    targets = [nets["target_global_critic"]] + ([nets["target_local_critic"]] if nets.get("local_critic") is not None else [])
    actor = nets["policy"].actor
    with torch.no_grad():
        z_fixed = encoder(batch.obs)
        next_z = target_encoder(batch.next_obs)
        next_actions = nets["target_policy"].actor(next_z)

    def encoder_part() -> None:
        with torch.no_grad():
            target_encoder(batch.next_obs)
        encoder(batch.obs).sum().backward()

    def critics_part() -> None:
        with torch.no_grad():
            extra = learner.lookahead(batch.next_obs, next_actions)
            for critic in targets:
                critic(next_z, next_actions, extra)
        z = z_fixed.clone().requires_grad_()
        extra = learner.lookahead(batch.obs, batch.actions)
        sum(critic(z, batch.actions, extra).sum() for critic in critics).backward()

    def actor_part() -> None:
        actions = learner.action_space.squash(actor.net(z_fixed))
        extra = learner.lookahead(batch.obs, actions)
        objective = sum(critic(z_fixed, actions, extra).sum() for critic in critics)
        torch.autograd.grad(objective, list(actor.parameters()))

    optimizers = [learner.critic_optimizer, learner.actor_optimizer]
    params = [[p for group in o.param_groups for p in group["params"]] for o in optimizers]
    every = [p for _, module in nets.items() for p in module.parameters()]  # targets too (the soft update)
    saved = [p.detach().clone() for p in every]
    states = [copy.deepcopy(o.state_dict()) for o in optimizers]  # state_dict() holds the live moments

    def optimiser_part() -> None:
        from ldectl.algos.stacked_adam import clip_members

        for optimizer, ps in zip(optimizers, params, strict=True):
            grads = [torch.ones_like(p) for p in ps]
            clip_members(grads, learner.members, learner.max_grad_norm)
            for p, g in zip(ps, grads, strict=True):
                p.grad = g
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
        learner.soft_update_targets()

    split = {"encoder": _best_ms(encoder_part, repeats, device), "critics": _best_ms(critics_part, repeats, device),
             "actor": _best_ms(actor_part, repeats, device), "optimiser": _best_ms(optimiser_part, repeats, device)}
    with torch.no_grad():  # undo the timed optimiser steps and soft updates
        for p, kept in zip(every, saved, strict=True):
            p.copy_(kept)
    for optimizer, state in zip(optimizers, states, strict=True):
        optimizer.load_state_dict(state)
    for ps in params:
        for p in ps:
            p.grad = None
    return split


def matmul_gflop(fn: Callable[[], Any]) -> float:
    """GFLOP of the matrix products one call of ``fn`` runs, as the profiler counts them."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        fn()
    return sum(e.flops for e in prof.key_averages() if e.key in _MATMULS) / 1e9


def sgemm_gflop_per_s(device: torch.device, repeats: int = 10) -> float:
    """The rate of a plain float32 :data:`SGEMM_SHAPE` product on ``device`` (fastest of ``repeats``)."""
    m, k, n = SGEMM_SHAPE
    a, b = torch.randn(m, k, device=device), torch.randn(k, n, device=device)
    return 2.0 * m * k * n / (_best_ms(lambda: a @ b, repeats, device) / 1000.0) / 1e9


def time_update(spec: ExperimentSpec, repeats: int, *, device: str | None = None) -> dict[str, Any]:
    """One update at the spec's batch size: the fastest of ``repeats`` and the mean, its parts, its matmul work."""
    trainer = loop_for(spec)(_bench_spec(spec, None), device=device, replay_capacity=_capacity(spec, 0))
    trainer.begin()
    _prefill(trainer)
    batch_size = spec.algorithm.batch_size
    batch = trainer.sample_batch()
    learner, dev = trainer.algo, trainer.device
    learner.update(batch)
    _sync(dev)
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        learner.update(batch)
    _sync(dev)
    mean_s = (time.perf_counter() - start) / repeats
    cpu_ms = 1000.0 * (time.process_time() - cpu_start) / repeats  # every thread's time: steadier on a shared machine
    fastest = _best_ms(lambda: learner.update(batch), repeats, dev)
    sample_ms = _best_ms(trainer.sample_batch, repeats, dev)
    gflop = matmul_gflop(lambda: learner.update(batch))
    return {
        "batch_size": batch_size, "num_agents": trainer.world.num_agents, "update_ms": 1000 * mean_s,
        "fastest_update_ms": fastest, "cpu_ms_per_update": cpu_ms, "sample_ms": sample_ms, "repeats": repeats,
        # the parts of an update are the MADDPG family's (value-based learners: none)
        "split_ms": update_split(learner, batch.with_members(), repeats, dev) if isinstance(batch, Batch) else {},
        "matmul_gflop": gflop, "matmul_gflop_per_s": gflop / (fastest / 1000.0),
        "sgemm_gflop_per_s": sgemm_gflop_per_s(dev),
    }


def bench_train(
    spec: ExperimentSpec,
    *,
    frames: int = 6_000,
    updates: int = 100,
    per_frames: int = 6_000,
    update_repeats: int | None = None,
    seeds: int = 1,
    device: str | None = None,
) -> dict[str, Any]:
    """All figures for ``spec`` (the default experiment unless given otherwise); ``update_repeats``
    defaults to 10 single updates, or 2 rollout updates for an on-policy learner."""
    on_policy = algorithm_entry(spec.algorithm.kind).loop == "on-policy"
    if update_repeats is None:
        update_repeats = ON_POLICY_REPEATS if on_policy else OFF_POLICY_REPEATS
    if frames < 1 or updates < 1 or per_frames < 1 or update_repeats < 1 or seeds < 1:
        raise ValueError("frames, updates, per_frames, update_repeats and seeds must all be at least 1")
    if on_policy:
        if seeds > 1:
            raise ValueError("seed groups train the MADDPG family only; bench an on-policy learner with seeds=1")
        return bench_on_policy(spec, frames=frames, update_repeats=update_repeats, device=device)
    ratio = updates * spec.training.num_envs / per_frames  # updates per batched step
    default = time_loop(spec, frames, device=device)
    at_ratio = time_loop(spec, frames, updates_per_step=ratio, device=device)
    at_ratio |= {"updates_per_frames": [updates, per_frames]}
    group = time_loop(spec, frames, device=device, seeds=seeds) if seeds > 1 else None
    update = time_update(spec, update_repeats, device=device)
    probe = loop_for(spec)(_bench_spec(spec, None), device=device, replay_capacity=_capacity(spec, 0))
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
        "seed_group": group,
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
