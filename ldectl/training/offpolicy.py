"""The off-policy loop: collect into a replay buffer, update from minibatches (the MADDPG family).

One iteration: act (uniform random actions during warm-up, then the
learner's actions with decaying Gaussian noise and a chance of a uniform
action) → one batched world step → store the B transitions (terminated =
done and not truncated; the per-drone rewards the learner asks for) → log
and restart the finished slots → updates at ``training.updates_per_step``
per batched step (fractions accumulate) → the ``update`` record, held-out
evaluation and checkpoint whose frame counts came due.

The replay buffer is persisted as write-once segments beside the
checkpoints (:class:`~ldectl.training.replay_store.ReplaySegments`), so an
interrupted run resumes with exactly the buffer it had. A finished run's
segments are removed unless ``training.keep_replay``; extending such a run
(``--resume RUN --steps MORE``) starts an empty buffer at the checkpoint's
frame and refills it from the policy (its actions with the exploration noise
of the schedule at that frame): updates wait until it holds the warm-up's
worth of transitions again, as they did at the start of the run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from ldectl.algos.learner import Batch
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.store.checkpoint import Checkpoint
from ldectl.store.registry import Run
from ldectl.training.exploration import NoiseSchedule, mix_uniform_actions, uniform_actions
from ldectl.training.lifecycle import MemberParts, TrainingLoop
from ldectl.training.replay import AGENT_MASK, ReplayBuffer
from ldectl.training.replay_store import PersistentReplay, ReplaySegments
from ldectl.training.seeds import STREAM_EXPLORE, STREAM_REPLAY


class OffPolicyTrainer(PersistentReplay, TrainingLoop):
    """The lifecycle plus a replay buffer, the exploration schedule and the update ratio.

    The buffer holds ``min(buffer_size, transitions the budget can produce)``
    unless ``replay_capacity`` is given (a resumed run keeps the capacity it
    started with).
    """

    streams = {"explore": STREAM_EXPLORE, "replay": STREAM_REPLAY}

    def __init__(
        self,
        spec: ExperimentSpec,
        *,
        run: Run | None = None,
        device: str | torch.device | None = None,
        budget: BudgetSpec | None = None,
        replay_capacity: int | None = None,
        clock: Callable[[], float] = time.perf_counter,
        parts: MemberParts | None = None,
    ) -> None:
        super().__init__(spec, run=run, device=device, budget=budget, clock=clock, parts=parts)
        self._padded = bool(getattr(self.world, "padded", False))
        obs_spec = self.scenario.observation
        self.replay_capacity = replay_capacity or budget_capacity(self.spec, self.budget, self.world.max_steps)
        self.replay = ReplayBuffer(
            self.replay_capacity,
            num_agents=self.world.num_agents,
            action_dims=self.world.action_dims,
            max_neighbours=obs_spec.max_neighbours,
            max_obstacles=obs_spec.max_obstacles,
            device=self.device,
            extra_fields={AGENT_MASK: ((self.world.num_agents,), torch.bool)} if self._padded else None,
        )
        self.noise = NoiseSchedule.from_spec(self.spec.training)
        self.segments = (
            ReplaySegments(run.dir / "replay", run.id, compression=self.spec.training.replay_compression)
            if run is not None else None
        )
        self.replay_refill = 0  # transitions the buffer must hold before updates (re)start after a refill

    def iteration(self) -> None:
        """One batched env step, its bookkeeping, and whatever updates, logs, evals and checkpoints come due."""
        c, t = self.counters, self.spec.training
        obs = self._obs
        assert obs is not None
        # collect
        if c.frames < t.warmup_steps:
            shape = (self.world.num_envs, self.world.num_agents)
            drawn = uniform_actions(shape, self.scenario.drone, self.generators["explore"], self.device)
            actions = self.algo.action_space.clip(drawn)
        else:
            actions = self.algo.act(obs, self.noise.std(c.frames), self.generators["explore"])
            if t.random_action_prob > 0.0:
                actions = mix_uniform_actions(
                    actions, t.random_action_prob, self.scenario.drone, self.generators["explore"], self.algo.action_space
                )
        actions = actions.to(self.world.dtype)
        extra = None
        if self._padded:  # the transition's real drones; padded ones store zero commands
            active = self.world.active
            actions = actions * active[..., None]
            extra = {AGENT_MASK: active}
        result = self.step_world(actions)
        self.replay.add(obs, actions, self.algo.rewards_for(result), result.team_reward, result.obs,
                        result.done & ~result.truncated, extra)
        self.after_step(result)

        # update
        if c.frames >= t.warmup_steps and self.can_sample() and len(self.replay) >= self.replay_refill:
            c.update_credit += t.updates_per_step
            while c.update_credit >= 1.0:
                c.update_credit -= 1.0
                self.add_update_stats(self.algo.update(self.sample_batch()))

        # log, evaluate, checkpoint
        self.log_eval_checkpoint_when_due({"replay_size": len(self.replay)})

    def can_sample(self) -> bool:
        """Whether the buffer holds a whole minibatch."""
        return len(self.replay) >= self.spec.algorithm.batch_size

    def sample_batch(self) -> Batch:
        """One minibatch of ``batch_size`` transitions from the replay stream."""
        return self.replay.sample(self.spec.algorithm.batch_size, self.generators["replay"])

    def exploration_record(self) -> dict[str, Any]:
        frames = self.counters.frames
        return {"noise_std": self.noise.std(frames) if frames >= self.spec.training.warmup_steps else None}

    # -- the replay on disk ----------------------------------------------------

    def loop_state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        return {}, self.replay_blobs()

    def load_loop_state(self, checkpoint: Checkpoint) -> None:
        """Restore the buffer exactly, or start it empty where the run's replay was removed for this checkpoint."""
        self.restore_replay(checkpoint)


def budget_capacity(spec: ExperimentSpec, budget: BudgetSpec, max_steps: int) -> int:
    """Replay slots worth allocating: ``buffer_size``, but never more than the budget can fill
    (the buffer is preallocated, so a short run should not reserve gigabytes)."""
    if budget.steps is not None:
        most = budget.steps + spec.training.num_envs  # the last batched step may overshoot
    else:
        most = ((budget.episodes or 0) + spec.training.num_envs) * max_steps
    return max(1, min(spec.algorithm.buffer_size, most))
