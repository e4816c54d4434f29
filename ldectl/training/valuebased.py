"""The value-based loop: ε-greedy collection over the discrete velocity set into a replay of sequences (QMIX, VDN, ROMA).

One iteration: the global state of every environment → each drone's action
index (uniform during ``training.warmup_steps`` frames, then the learner's
ε-greedy choice) → its commanded velocity from the velocity table → one
batched world step → store the B transitions with the states before and
after, the previous actions, *terminated* (done and not truncated) and
*ended* (done at all) → log and restart the finished slots → updates at
``training.updates_per_step`` per batched step, each on a batch of sequences
→ the ``update`` record, held-out evaluation and checkpoint that came due.

ε (:class:`EpsilonSchedule`) falls linearly from ``epsilon_start`` to
``epsilon_finish`` over ``epsilon_anneal_frames`` frames. The references
count steps of a single environment; a frame here is one step of one of the
B environments, i.e. one stored transition, so the schedule spends the same
number of transitions on exploration whatever B is (B = 64 anneals pymarl2's
100,000 steps in 1,563 batched steps).

Sequences. The world adds B transitions per batched step in environment
order, so the transition g of the ring belongs to environment g mod B and
g + B is the same environment one step later. A sequence is L such rows,
g, g + B, …, g + (L − 1)·B, all inside the ring's window; it may cross an
episode boundary, which the stored ``ended`` flags cut (see
:func:`~ldectl.algos.value_decomposition.lambda_returns`). Starts are drawn
uniformly from the replay stream, so every stored step is equally likely to
be in a sequence except near the window's newest end.

The replay is persisted as write-once segments beside the checkpoints
(:class:`~ldectl.training.replay_store.ReplaySegments`), the previous actions
inside each checkpoint, so an interrupted run resumes exactly.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from ldectl.algos.qmix import check_velocity_set
from ldectl.algos.value_decomposition import SequenceBatch
from ldectl.errors import SpecError
from ldectl.sim.state import DRONE_STATE_DIM, OBSTACLE_STATE_DIM, GlobalState, global_state
from ldectl.sim.types import Observation
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.store.checkpoint import Checkpoint
from ldectl.store.registry import Run
from ldectl.training.lifecycle import TrainingLoop
from ldectl.training.offpolicy import budget_capacity
from ldectl.training.replay import ReplayBuffer
from ldectl.training.replay_store import PersistentReplay, ReplaySegments
from ldectl.training.seeds import STREAM_EXPLORE, STREAM_REPLAY

_OBS_KEYS = ("self_features", "neighbours", "neighbour_mask", "obstacles", "obstacle_mask")
_STATE_KEYS = ("drones", "obstacles", "obstacle_mask")
_PREVIOUS = "value_loop/previous_actions"


@dataclass(frozen=True)
class EpsilonSchedule:
    """ε falling linearly from ``start`` to ``finish`` over ``anneal_frames`` frames, then flat (pymarl's schedule)."""

    start: float
    finish: float
    anneal_frames: int

    @classmethod
    def from_spec(cls, algorithm: Any) -> EpsilonSchedule:
        return cls(algorithm.epsilon_start, algorithm.epsilon_finish, algorithm.epsilon_anneal_frames)

    def value(self, frame: int) -> float:
        progress = min(max(frame, 0) / self.anneal_frames, 1.0)
        return self.start + (self.finish - self.start) * progress


class ValueBasedTrainer(PersistentReplay, TrainingLoop):
    """The lifecycle plus ε-greedy collection, a replay of transitions with global states, and sequence batches.

    The replay holds ``min(buffer_size, transitions the budget can produce)``
    unless ``replay_capacity`` is given (a resumed run keeps the capacity it started with).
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
    ) -> None:
        spec = inline_specs(spec)
        check_velocity_set(spec.algorithm, spec.scenario)  # type: ignore[arg-type]
        super().__init__(spec, run=run, device=device, budget=budget, clock=clock)
        a, obs_spec = self.spec.algorithm, self.scenario.observation
        n, m, b = self.world.num_agents, self.world.num_obstacles, self.world.num_envs
        self.sequence_length: int = a.sequence_length  # type: ignore[union-attr]
        self.num_actions = self.algo.num_actions  # type: ignore[attr-defined]
        f32 = torch.float32
        state_fields = {"drones": ((n, DRONE_STATE_DIM), f32), "obstacles": ((m, OBSTACLE_STATE_DIM), f32),
                        "obstacle_mask": ((m,), torch.bool)}
        extra = {f"{prefix}/{key}": shape for prefix in ("state", "next_state") for key, shape in state_fields.items()}
        extra |= {"previous_actions": ((n,), torch.int64), "ended": ((), torch.bool)}
        self.replay_capacity = replay_capacity or budget_capacity(self.spec, self.budget, self.world.max_steps)
        self.replay = ReplayBuffer(
            self.replay_capacity, num_agents=n, action_dims=self.world.action_dims, max_neighbours=obs_spec.max_neighbours,
            max_obstacles=obs_spec.max_obstacles, device=self.device, action_shape=(), action_dtype=torch.int64,
            extra_fields=extra,
        )
        if self.replay.capacity <= (self.sequence_length - 1) * b:
            raise SpecError(
                f"a replay of {self.replay.capacity} transitions cannot hold one sequence of {self.sequence_length} steps "
                f"of {b} environments", "algorithm.buffer_size", "raise buffer_size or lower sequence_length",
            )
        self.epsilon = EpsilonSchedule.from_spec(a)
        self.segments = ReplaySegments(run.dir / "replay", run.id) if run is not None else None
        self.previous_actions = torch.full((b, n), self.num_actions, dtype=torch.int64, device=self.device)
        self.replay_refill = 0  # transitions the buffer must hold before updates (re)start after a refill

    # -- collect and update ----------------------------------------------------

    def iteration(self) -> None:
        """One batched env step, its bookkeeping, and whatever updates, logs, evals and checkpoints come due."""
        c, t = self.counters, self.spec.training
        obs = self._obs
        assert obs is not None
        # collect
        state = global_state(self.world)
        if c.frames < t.warmup_steps:
            shape = (self.world.num_envs, self.world.num_agents)
            actions = torch.randint(0, self.num_actions, shape, generator=self.generators["explore"]).to(self.device)
        else:
            actions = self.algo.choose(obs, self.epsilon.value(c.frames), self.generators["explore"])  # type: ignore[attr-defined]
        result = self.step_world(self.algo.policy.velocities(actions))  # type: ignore[operator]
        next_state = global_state(self.world)
        extra = {f"state/{k}": v for k, v in state.tensors().items()}
        extra |= {f"next_state/{k}": v for k, v in next_state.tensors().items()}
        extra |= {"previous_actions": self.previous_actions, "ended": result.done}
        self.replay.add(obs, actions, self.algo.rewards_for(result), result.team_reward, result.obs,
                        result.done & ~result.truncated, extra)
        none = torch.full_like(actions, self.num_actions)
        self.previous_actions = torch.where(result.done.unsqueeze(-1), none, actions)
        self.after_step(result)

        # update
        if c.frames >= t.warmup_steps and self.can_sample() and len(self.replay) >= self.replay_refill:
            c.update_credit += t.updates_per_step
            while c.update_credit >= 1.0:
                c.update_credit -= 1.0
                self.add_update_stats(self.algo.update(self.sample_batch()))  # type: ignore[arg-type]

        # log, evaluate, checkpoint
        self.log_eval_checkpoint_when_due({"replay_size": len(self.replay), "epsilon": self.epsilon.value(c.frames)})

    def can_sample(self) -> bool:
        """Whether the ring holds at least one whole sequence."""
        return len(self.replay) > (self.sequence_length - 1) * self.world.num_envs

    def sample_batch(self) -> SequenceBatch:
        """batch_size / L sequences of L consecutive steps of one environment each (module docstring)."""
        length, b = self.sequence_length, self.world.num_envs
        count = self.spec.algorithm.batch_size // length
        size, span = len(self.replay), (length - 1) * b
        starts = torch.randint(0, size - span, (count,), generator=self.generators["replay"])
        oldest = self.replay.position - size
        slots = (oldest + starts.unsqueeze(1) + torch.arange(length) * b) % self.replay.capacity
        rows = self.replay.rows(slots.reshape(-1))

        def observation(prefix: str) -> Observation:
            return Observation(**{k: rows[f"{prefix}/{k}"] for k in _OBS_KEYS})

        def state(prefix: str) -> GlobalState:
            return GlobalState(**{k: rows[f"{prefix}/{k}"] for k in _STATE_KEYS})

        actions = rows["actions"]
        return SequenceBatch(
            obs=observation("obs"), next_obs=observation("next_obs"), state=state("state"), next_state=state("next_state"),
            actions=actions, previous_actions=rows["previous_actions"], rewards=rows["rewards"],
            terminated=rows["terminated"], ended=rows["ended"], agent_mask=torch.ones_like(actions, dtype=torch.bool),
            sequence_length=length,
        )

    def exploration_record(self) -> dict[str, Any]:
        return {"epsilon": self.epsilon.value(self.counters.frames)}

    # -- state beyond the lifecycle's -----------------------------------------------

    def loop_state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        return {_PREVIOUS: self.previous_actions.cpu()}, self.replay_blobs()

    def load_loop_state(self, checkpoint: Checkpoint) -> None:
        previous = checkpoint.tensors[_PREVIOUS]
        if tuple(previous.shape) != tuple(self.previous_actions.shape):
            raise ValueError(f"previous actions of shape {tuple(previous.shape)}, expected {tuple(self.previous_actions.shape)}")
        self.previous_actions = previous.to(self.device, torch.int64)
        self.restore_replay(checkpoint)
