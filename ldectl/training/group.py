"""A seed group: G runs of one experiment (seeds differ) trained in one process, one batched world, stacked networks.

:class:`SeedGroup` owns what its members share: one :class:`~ldectl.sim.World`
of G·B environments (member g flies environments g·B … g·B + B − 1), its
:class:`~ldectl.training.world_tape.WorldTape`, and one learner whose
networks are stacked over the members (a family's ``build_group`` in
:mod:`ldectl.algos.registry`). Each member is an ordinary training loop of
its family (:class:`~ldectl.training.lifecycle.TrainingLoop` subclass) built
with :class:`~ldectl.training.lifecycle.MemberParts`: it keeps its own run,
counters, random streams, replay, records, held-out evaluations and
checkpoints, and sees the group's world, tape and learner through the
slices below. A member's checkpoint is a single run's checkpoint, so any
member can later be resumed alone, and a whole group can be resumed together.

A subclass supplies :meth:`SeedGroup.iteration` (collect for every member,
one batched world step, then the updates), as a loop does for one run; the
off-policy one is :class:`~ldectl.training.offpolicy_group.OffPolicyGroup`.
Members step in lockstep: every member has made the same number of frames and
updates after each iteration. A member whose budget is spent (an episode
budget ends at different frames) finishes as a single run would and is left
alone from then on; the group goes on until every member is done.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch

from ldectl.algos.registry import algorithm_entry
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.sim.threads import ThreadChoice, ThreadGovernor
from ldectl.sim.types import Observation
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.store.checkpoint import Checkpoint
from ldectl.store.registry import Run
from ldectl.training.lifecycle import MemberParts, ProgressSnapshot, TrainingLoop, TrainObserver
from ldectl.training.seeds import STREAM_INIT, derive_seed
from ldectl.training.world_tape import WorldTape

logger = logging.getLogger(__name__)


def _member_mask(mask: torch.Tensor, g: int, b: int, total: int) -> torch.Tensor:
    full = torch.zeros(total, dtype=torch.bool, device=mask.device)
    full[g * b : (g + 1) * b] = mask.to(torch.bool).reshape(-1)
    return full


class WorldSlice:
    """Member g's B environments of the group's world, with the part of the World interface a member loop uses."""

    def __init__(self, world: World, g: int, b: int) -> None:
        self.world, self.g, self.b = world, g, b
        self.rows = slice(g * b, (g + 1) * b)

    num_agents = property(lambda self: self.world.num_agents)
    num_obstacles = property(lambda self: self.world.num_obstacles)
    action_dims = property(lambda self: self.world.action_dims)
    max_steps = property(lambda self: self.world.max_steps)
    dtype = property(lambda self: self.world.dtype)
    device = property(lambda self: self.world.device)
    dt = property(lambda self: self.world.dt)

    @property
    def num_envs(self) -> int:
        return self.b

    def _global(self, mask: torch.Tensor) -> torch.Tensor:
        return _member_mask(torch.as_tensor(mask), self.g, self.b, self.world.num_envs)

    def reset(self, seeds: torch.Tensor) -> Observation:
        self.world.reset_at(self._global(torch.ones(self.b, dtype=torch.bool)), seeds)
        return self.observe()

    def reset_at(self, mask: torch.Tensor, seeds: torch.Tensor) -> None:
        self.world.reset_at(self._global(mask.cpu()), seeds)

    def finished_metrics(self, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.world.finished_metrics(self._global(mask))

    def observe(self) -> Observation:
        return self.world.observe().map(lambda t: t[self.rows])

    seeds = property(lambda self: self.world.seeds[self.rows])
    positions = property(lambda self: self.world.positions[self.rows])
    velocities = property(lambda self: self.world.velocities[self.rows])


class TapeSlice:
    """Member g's rows of the group's world tape; restoring only loads them (the group replays once for all)."""

    def __init__(self, tape: WorldTape, world: WorldSlice) -> None:
        self.tape, self.world = tape, world
        self.rows = world.rows

    def restart(self, done: torch.Tensor) -> None:
        self.tape.restart(self.world._global(done))

    def state_tensors(self) -> dict[str, torch.Tensor]:
        return {key: value[self.rows] for key, value in self.tape.state_tensors().items()}

    def restore(self, tensors: dict[str, torch.Tensor]) -> None:
        self.tape.history[self.rows] = tensors["world/history"].to(self.tape.history.device)
        self.tape.episode_steps[self.rows] = tensors["world/episode_steps"].to(self.tape.episode_steps.device)
        self.saved = tensors

    def matches(self, tensors: dict[str, torch.Tensor]) -> bool:
        return True  # checked by the group after its one replay (SeedGroup.load_states)


class MemberLearner:
    """Member g of a group learner, seen through the single-run learner interface a member loop uses
    (its policy for evaluation, its state for checkpoints); acting and updating are the group's."""

    def __init__(self, group_learner: Any, g: int) -> None:
        self.learner, self.g = group_learner, g
        self.kind = group_learner.kind

    @property
    def policy(self) -> torch.nn.Module:
        return self.learner.member_policy(self.g)

    @property
    def action_space(self) -> Any:
        return self.learner.action_space

    def rewards_for(self, step: Any) -> torch.Tensor:
        return self.learner.rewards_for(step)

    def state_dict(self) -> dict[str, Any]:
        return self.learner.member_state_dict(self.g)

    def load_state_dict(self, state: Any) -> None:
        self.learner.load_member_state_dict(self.g, state)


def check_group(specs: Sequence[ExperimentSpec]) -> None:
    """Members must be one experiment but for the seed (their world and networks are shared)."""
    if not specs:
        raise ValueError("a seed group needs at least one member")
    if specs[0].formations is not None or specs[0].scenarios is not None:
        raise ValueError(
            "seed groups (train --seeds) fly one formation and scenario; train a formation or scenario mix one seed "
            "at a time (--seed N)"
        )
    seeds = [s.seed for s in specs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {seeds} repeat; give each seed once")
    first = specs[0].model_dump(mode="json", exclude={"seed", "name"})
    for spec in specs[1:]:
        if spec.model_dump(mode="json", exclude={"seed", "name"}) != first:
            raise ValueError(f"seed {spec.seed}'s experiment differs from seed {specs[0].seed}'s beyond the seed")


class SeedGroup:
    """One world of G·B environments, one stacked learner and G member loops of class ``member_loop``.

    ``specs`` (one per member, differing only in seed), ``runs`` (one per member, or None each),
    ``member_options`` (constructor arguments per member, e.g. a resumed replay capacity).
    """

    member_loop: type[TrainingLoop] = TrainingLoop

    def __init__(
        self,
        specs: Sequence[ExperimentSpec],
        *,
        runs: Sequence[Run | None] | None = None,
        device: str | torch.device | None = None,
        budget: BudgetSpec | None = None,
        member_options: Sequence[dict[str, Any]] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        specs = [inline_specs(s) for s in specs]
        check_group(specs)
        first = specs[0]
        self.specs, self.size = specs, len(specs)
        self.device = resolve_device(device or first.device)
        b = first.training.num_envs
        self.envs_per_member = b
        self.world = World(first.scenario, first.formation, b * self.size, device=self.device)
        self.tape = WorldTape(self.world)
        entry = algorithm_entry(first.algorithm.kind)
        if entry.build_group is None:
            raise ValueError(f"{first.algorithm.kind} has no group learner; train its seeds one by one")
        self.learner = entry.build_group(
            first.algorithm, first.scenario.drone, first.scenario.observation, self.world.num_agents, self.device,
            seeds=[derive_seed(s.seed, STREAM_INIT) for s in specs], dt=first.scenario.episode.dt,
        )
        runs = list(runs) if runs is not None else [None] * self.size
        options = list(member_options) if member_options is not None else [{}] * self.size
        self.members: list[TrainingLoop] = []
        for g, spec in enumerate(specs):
            view = WorldSlice(self.world, g, b)
            parts = MemberParts(world=view, algo=MemberLearner(self.learner, g), tape=TapeSlice(self.tape, view))
            self.members.append(self.member_loop(spec, run=runs[g], device=self.device, budget=budget, clock=clock,
                                                 parts=parts, **options[g]))
        self.done = [False] * self.size
        self._obs: Observation | None = None

    # -- what a group loop supplies --------------------------------------------

    def iteration(self) -> None:
        """One step for every member still training: collect, one batched world step, updates, logs."""
        raise NotImplementedError

    # -- setup -----------------------------------------------------------------

    def begin(self) -> None:
        """Start every member's first episodes (fresh runs)."""
        seeds = [m._take_seeds(self.envs_per_member) for m in self.members]
        self._obs = self.world.reset(torch.cat(seeds))

    def load_states(self, checkpoints: Sequence[Checkpoint]) -> None:
        """Restore every member from its checkpoint (all written at the same frame) and rebuild the world once."""
        frames = {c.json_blobs["trainer"]["frames"] for c in checkpoints}
        if len(frames) != 1:
            raise ValueError(f"the members' last checkpoints are at different frames {sorted(frames)}; "
                             "resume them one by one")
        for member, checkpoint in zip(self.members, checkpoints, strict=True):
            member.load_state(checkpoint)
        seeds = torch.cat([m.tape.saved["world/seeds"].cpu() for m in self.members])
        self._obs = self.tape.restore({"world/history": self.tape.history, "world/episode_steps": self.tape.episode_steps,
                                       "world/seeds": seeds})
        for member in self.members:
            saved = member.tape.saved
            view = member.world
            if not (torch.equal(view.positions.cpu(), saved["world/positions"].cpu())
                    and torch.equal(view.velocities.cpu(), saved["world/velocities"].cpu())):
                logger.warning("the rebuilt world differs from the checkpointed one (another device?); resume is not exact")

    # -- the loop ----------------------------------------------------------------

    def active(self) -> list[int]:
        """Members still training."""
        return [g for g in range(self.size) if not self.done[g]]

    def step_world(self, actions: torch.Tensor) -> Any:
        """Fly ``actions`` (G·B, N, A) for one batched step, taping them; every member counts its B frames."""
        actions = actions.to(self.world.dtype)
        self.tape.record(actions)
        result = self.world.step(actions)
        self.tape.advance()
        for member in self.members:
            member.counters.frames += self.envs_per_member
            member.counters.env_steps += 1
        return result

    def snapshot(self) -> ProgressSnapshot:
        """Progress over the group: done/total of the slowest member, the members' mean reward and rates."""
        snaps = [m.snapshot() for m in self.members]
        def mean(key: str) -> float | None:
            values = [getattr(s, key) for s in snaps if getattr(s, key) is not None]
            return sum(values) / len(values) if values else None
        best = [s.best_score for s in snaps if s.best_score is not None]
        return ProgressSnapshot(
            unit=snaps[0].unit, done=min(s.done for s in snaps), total=snaps[0].total, frames=snaps[0].frames,
            episodes=sum(s.episodes for s in snaps), swarm_reward=mean("swarm_reward"), completion=mean("completion"),
            collision=mean("collision"), best_score=max(best) if best else None,
        )

    def train(
        self, *, should_stop: Callable[[], bool] | None = None, observer: TrainObserver | None = None,
        threads: ThreadChoice | None = None,
    ) -> list[str]:
        """Run until every member's budget is spent or ``should_stop()``; each member's status, in order.

        A member that is done runs its final evaluation and checkpoint as a single run does; on a stop
        every member still training checkpoints and is ``interrupted``.
        """
        if self._obs is None:
            raise RuntimeError("call begin() or load_states() before train()")
        stop = should_stop or (lambda: False)
        governor = ThreadGovernor(threads) if threads is not None and threads.is_auto else None
        statuses = ["finished"] * self.size
        start = time.perf_counter()
        for member in self.members:
            member._started_at = member.clock()
        if observer is not None:
            observer.start(self.snapshot())
        try:
            self._finish_spent()
            while self.active():
                self.iteration()
                self._finish_spent()
                if governor is not None:
                    governor.tick()
                if observer is not None:
                    observer.update(self.snapshot())
                if self.active() and stop():
                    for g in self.active():
                        statuses[g] = "interrupted"
                        self._finalize(g, evaluate=False)
                    break
        finally:
            if observer is not None:
                observer.stop()
        logger.info("seed group of %d trained in %.1f s", self.size, time.perf_counter() - start)
        return statuses

    def _finish_spent(self) -> None:
        for g in self.active():
            if self.members[g].budget_spent():
                self._finalize(g, evaluate=True)

    def _finalize(self, g: int, *, evaluate: bool) -> None:
        """What a single run does when its loop ends: the last evaluation (when finished) and checkpoint."""
        member, c = self.members[g], self.members[g].counters
        if evaluate and c.last_eval_frame != c.frames:
            member.evaluate_now()
        if c.last_checkpoint_frame != c.frames:
            member.checkpoint_now()
        member.counters.wall_s = member.elapsed()
        member._started_at = None
        self.done[g] = True
