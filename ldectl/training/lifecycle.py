"""The run lifecycle every training loop shares: world, learner, counters, held-out evaluations, checkpoints.

:class:`TrainingLoop` owns what does not depend on how a learner collects
its data: the batched world and its tape (for exact resume), the learner
built from the registry, the named random streams, the counters, the
held-out evaluations that pick ``best``, the ``metrics.jsonl`` records, the
checkpoints (``best`` and ``last``, each followed by a rebuild of
``metrics.h5``) and their restoration, and the loop that
runs iterations until the budget is spent or a stop is asked for. A
subclass supplies :meth:`TrainingLoop.iteration` (collect, then update) and
whatever state of its own a checkpoint must carry (:meth:`loop_state`,
:meth:`load_loop_state`); the off-policy loop is
:class:`~ldectl.training.offpolicy.OffPolicyTrainer`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldectl.algos.registry import build_algorithm
from ldectl.errors import CheckpointError, SpecError
from ldectl.evaluation.records import metric_means
from ldectl.evaluation.runner import EvalResult, encounter_summary, evaluate, rollout, summarize_records
from ldectl.sim.device import resolve_device
from ldectl.sim.hashing import SEED_MAX
from ldectl.sim.threads import ThreadChoice, ThreadGovernor
from ldectl.sim.types import Observation
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.loading import to_yaml
from ldectl.specs.resolve import inline_specs
from ldectl.store.checkpoint import TRAINING_CHECKPOINT, Checkpoint, save_checkpoint
from ldectl.store.metrics_h5 import rebuild_metrics_h5
from ldectl.store.registry import Run
from ldectl.store.state_tensors import join_state, restore_rng_state, rng_state_tensors, split_state
from ldectl.training.mixing import Mixture
from ldectl.training.progress import Counters, MemberParts, ProgressSnapshot, TrainObserver, eval_score
from ldectl.training.seeds import SEEDS_PER_EXPERIMENT, STREAM_INIT, derive_seed
from ldectl.training.world_tape import WorldTape

logger = logging.getLogger(__name__)


class TrainingLoop:
    """World, learner, generators and counters of one training run, and its lifecycle.

    ``spec`` is resolved inline here if it is not already. ``run`` (optional)
    receives metrics records and checkpoints; without it, records collect in
    :attr:`records` and nothing is written. ``budget`` overrides
    ``spec.budget`` (a resumed run's new total). ``parts`` makes the loop a
    member of a seed group: it then keeps its own counters, generators,
    records, evaluations and checkpoints, and borrows the world and the
    learner (the group steps and updates them for all its members).
    """

    streams: dict[str, int] = {}  # named torch generators of the loop: name → stream number (see training.seeds)

    def __init__(
        self,
        spec: ExperimentSpec,
        *,
        run: Run | None = None,
        device: str | torch.device | None = None,
        budget: BudgetSpec | None = None,
        clock: Callable[[], float] = time.perf_counter,
        parts: MemberParts | None = None,
    ) -> None:
        spec = inline_specs(spec)
        self.spec = spec
        self.spec_text = to_yaml(spec)
        self.scenario, self.formation = spec.scenario, spec.formation
        self.run = run
        self.budget = budget or spec.budget
        self.clock = clock
        self.device = resolve_device(device or spec.device)
        t = spec.training
        self.mixture = Mixture(spec)
        if parts is None:
            self.world: Any = self.mixture.world(t.num_envs, self.device)
            self.algo: Any = build_algorithm(
                spec.algorithm, self.scenario.drone, self.scenario.observation, self.world.num_agents, self.device,
                seed=derive_seed(spec.seed, STREAM_INIT), dt=self.scenario.episode.dt,
            )
            self.tape: Any = WorldTape(self.world)
        else:
            self.world, self.algo, self.tape = parts.world, parts.algo, parts.tape
        self.counters = Counters(next_eval=t.eval_every, next_checkpoint=t.checkpoint_every, next_log=t.log_every)
        self.records: list[dict[str, Any]] = []
        self.notes: list[dict[str, Any]] = []  # how a resumed run differs from an exact continuation: {"kind", "message", ...}
        self.generators = {
            name: torch.Generator().manual_seed(derive_seed(spec.seed, stream)) for name, stream in self.streams.items()
        }
        self._obs: Observation | None = None
        self._started_at: float | None = None
        # called with (frames, score) after each held-out evaluation; True stops the run as "pruned"
        self.on_eval: Callable[[int, float], bool] | None = None
        self._pruned = False

    # -- what a loop supplies --------------------------------------------------

    def iteration(self) -> None:
        """One step of the loop: collect, update, and whatever logs, evals and checkpoints come due."""
        raise NotImplementedError

    def loop_state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The loop's own checkpoint state beyond the lifecycle's, as named tensors and JSON blobs."""
        return {}, {}

    def load_loop_state(self, checkpoint: Checkpoint) -> None:
        """Restore what :meth:`loop_state` wrote."""

    def write_persistent(self) -> dict[str, Any]:
        """Write the loop's on-disk state a checkpoint refers to (e.g. replay segments); returns blobs for it."""
        return {}

    def prune_persistent(self) -> None:
        """Drop on-disk state no checkpoint refers to any more (after a checkpoint was recorded)."""

    def discard_persistent(self) -> None:
        """Delete all of the loop's on-disk state (a run restarted from scratch)."""

    @classmethod
    def resume_options(cls, checkpoint: Checkpoint) -> dict[str, Any]:
        """Constructor arguments a resumed run takes from its checkpoint."""
        return {}

    # -- setup ---------------------------------------------------------------

    def begin(self) -> None:
        """Start every slot's first episode (a fresh run)."""
        seeds = self._take_seeds(self.world.num_envs)
        choices = self.mixture.draw(seeds, self.progress())
        self._obs = self.world.reset(seeds) if choices is None else self.world.reset(seeds, choices)

    def progress(self) -> float:
        """The fraction of the budget spent, in [0, 1] (what a curriculum's ``from_progress`` is compared with)."""
        if self.budget.episodes is not None:
            return min(1.0, self.counters.episodes / self.budget.episodes)
        return min(1.0, self.counters.frames / max(1, self.budget.steps or 1))

    def _take_seeds(self, k: int) -> torch.Tensor:
        """The next ``k`` training episode seeds: offset + seed·2^32 + episode number."""
        t = self.spec.training
        base = t.train_seed_offset + self.spec.seed * SEEDS_PER_EXPERIMENT + self.counters.episodes_started
        if base + k - 1 > SEED_MAX or self.counters.episodes_started + k > SEEDS_PER_EXPERIMENT:
            raise SpecError(
                f"training seed {base + k - 1}", "exceeds the 63-bit seed range",
                "use a smaller experiment seed or train_seed_offset",
            )
        self.counters.episodes_started += k
        return torch.arange(base, base + k, dtype=torch.int64)

    # -- the loop ------------------------------------------------------------

    def budget_spent(self) -> bool:
        if self.budget.episodes is not None:
            return self.counters.episodes >= self.budget.episodes
        return self.counters.frames >= (self.budget.steps or 0)

    def snapshot(self) -> ProgressSnapshot:
        c = self.counters
        by_episodes = self.budget.episodes is not None
        recent = np.asarray(c.recent, dtype=float).reshape(-1, 3)
        means = recent.mean(axis=0).tolist() if len(recent) else [None, None, None]
        return ProgressSnapshot(
            unit="episodes" if by_episodes else "frames",
            done=c.episodes if by_episodes else c.frames,
            total=int(self.budget.episodes if by_episodes else self.budget.steps or 0),
            frames=c.frames,
            episodes=c.episodes,
            swarm_reward=means[0],
            completion=means[1],
            collision=means[2],
            best_score=c.best_score,
        )

    def train(
        self, *, should_stop: Callable[[], bool] | None = None, observer: TrainObserver | None = None,
        threads: ThreadChoice | None = None,
    ) -> str:
        """Run until the budget is spent (``"finished"``), ``should_stop()`` (``"interrupted"``) or
        :attr:`on_eval` asks to stop (``"pruned"``).

        Either way the state is checkpointed at the end (when a run is attached).
        An ``auto`` thread choice is re-measured as the loop goes on (:class:`ThreadGovernor`).
        """
        if self._obs is None:
            raise RuntimeError("call begin() or load_state() before train()")
        stop = should_stop or (lambda: False)
        governor = ThreadGovernor(threads) if threads is not None and threads.is_auto else None
        self._started_at = self.clock()
        if observer is not None:
            observer.start(self.snapshot())
        try:
            status = "finished"
            while not self.budget_spent():
                self.iteration()
                if governor is not None:
                    governor.tick()
                if observer is not None:
                    observer.update(self.snapshot())
                if self._pruned:
                    status = "pruned"
                    break
                if stop():
                    status = "interrupted"
                    break
            if status == "finished" and self.counters.last_eval_frame != self.counters.frames:
                self.evaluate_now()
            if self.counters.last_checkpoint_frame != self.counters.frames:
                self.checkpoint_now()
        finally:
            if observer is not None:
                observer.stop()
        return status

    def step_world(self, actions: torch.Tensor) -> Any:
        """Fly ``actions`` (B, N, A) for one batched step, taping them; returns the world's step result."""
        actions = actions.to(self.world.dtype)
        self.tape.record(actions)
        result = self.world.step(actions)
        self.tape.advance()
        self.counters.frames += self.world.num_envs
        self.counters.env_steps += 1
        return result

    def after_step(self, result: Any) -> None:
        """Log and restart the episodes that ended with this step; keep the observation to act on next."""
        done = result.done
        if bool(done.any()):
            self._finish_episodes(done)
            self._obs = self.world.observe()
        else:
            self._obs = result.obs

    def add_update_stats(self, stats: dict[str, float], steps: int = 1) -> None:
        """Count ``steps`` updates (gradient steps) and add their statistics to the next ``update`` record."""
        c = self.counters
        c.updates += steps
        c.loss_count += 1
        for key, value in stats.items():
            c.loss_sums[key] = c.loss_sums.get(key, 0.0) + value

    def log_eval_checkpoint_when_due(self, log_extra: dict[str, Any] | None = None) -> None:
        """Write the ``update`` record, run the held-out evaluation and the checkpoint whose frame counts came due.

        Every schedule advances before anything is written, so a checkpoint taken here (a new ``best`` too)
        already holds the next due frames, and a run resumed from it does not repeat this frame's work.
        """
        c, t = self.counters, self.spec.training
        log_due, eval_due, checkpoint_due = c.frames >= c.next_log, c.frames >= c.next_eval, c.frames >= c.next_checkpoint
        if log_due:
            c.next_log += t.log_every * max(1, (c.frames - c.next_log) // t.log_every + 1)
        if eval_due:
            c.next_eval += t.eval_every * max(1, (c.frames - c.next_eval) // t.eval_every + 1)
        if checkpoint_due:
            c.next_checkpoint += t.checkpoint_every * max(1, (c.frames - c.next_checkpoint) // t.checkpoint_every + 1)
        if log_due:
            self._log_updates(log_extra or {})
        if eval_due:
            self.evaluate_now()
        if checkpoint_due and c.last_checkpoint_frame != c.frames:
            self.checkpoint_now()

    def exploration_record(self) -> dict[str, Any]:
        """Fields of a ``train`` record that describe the loop's exploration (e.g. ``noise_std``)."""
        return {}

    def _finish_episodes(self, done: torch.Tensor) -> None:
        """Log the episodes that ended with this step and start new ones in their slots."""
        c = self.counters
        metrics = self.world.finished_metrics(done)
        k = int(done.sum())
        n = self.world.num_agents
        drone_reward = metrics["episode_reward"].cpu()
        completion = metrics["completion_rate"].cpu()
        collision = metrics["collision_rate"].cpu()
        drawn = self.mixture.counts(self.world.choices[done.cpu()]) if self.mixture.mixed else {}
        swarm_reward = float(drone_reward.mean()) * n
        if getattr(self.world, "padded", False):  # each episode's swarm is its own formation's N
            sizes = self.world.active[done].sum(1).cpu().to(drone_reward.dtype)
            swarm = drone_reward * sizes
            swarm_reward = float(swarm.mean())
        else:
            swarm = drone_reward * n
        c.episodes += k
        for row in zip(swarm.tolist(), completion.tolist(), collision.tolist(), strict=True):
            c.recent.append(list(row))
        del c.recent[: max(0, len(c.recent) - self.spec.training.num_envs)]
        self._emit(
            {
                "kind": "train",
                "frames": c.frames,
                "episodes": c.episodes,
                "batch_episodes": k,
                "swarm_reward": swarm_reward,
                "drone_reward": float(drone_reward.mean()),
                "completion_rate": float(completion.mean()),
                "collision_rate": float(collision.mean()),
                "episode_steps": float(metrics["steps"].double().mean()),
                **drawn,
                **self.exploration_record(),
            }
        )
        seeds = self._take_seeds(k)
        choices = self.mixture.draw(seeds, self.progress())
        if choices is None:
            self.world.reset_at(done, seeds)
        else:
            self.world.reset_at(done, seeds, choices)
        self.tape.restart(done)

    def _log_updates(self, extra: dict[str, Any]) -> None:
        c = self.counters
        if c.loss_count == 0:
            return
        record: dict[str, Any] = {"kind": "update", "frames": c.frames, "episodes": c.episodes, "updates": c.updates}
        record |= {key: value / c.loss_count for key, value in c.loss_sums.items()}
        record |= extra
        self._emit(record)
        c.loss_sums, c.loss_count = {}, 0

    def evaluate_now(self) -> EvalResult:
        """Held-out evaluation of the current policy; a new best score writes the ``best`` checkpoint."""
        c, t = self.counters, self.spec.training
        if self.mixture.mixed:
            result = self._evaluate_mixture()
        else:
            result = evaluate(
                self.algo.policy, self.scenario, self.formation, t.eval_episodes, t.eval_seed,
                device=self.device, policy_name=self.spec.algorithm.kind, run_id=self.run.id if self.run else None,
            )
        score = eval_score(result.metrics)
        means = metric_means(result.metrics)
        is_best = c.best_score is None or score > c.best_score
        c.last_eval_frame, c.last_eval = c.frames, means
        if is_best:
            c.best_score, c.best_frame, c.best_eval = score, c.frames, means
        self._emit({"kind": "eval", "frames": c.frames, "episodes": c.episodes, "updates": c.updates,
                    "score": score, "best": is_best, "eval_episodes": t.eval_episodes, "eval_seed": t.eval_seed, **means})
        for formation in t.held_out_formations:
            held = evaluate(
                self.algo.policy, self.scenario, formation, t.eval_episodes, t.eval_seed,
                device=self.device, policy_name=self.spec.algorithm.kind, run_id=self.run.id if self.run else None,
            )
            self._emit({"kind": "held_out", "frames": c.frames, "episodes": c.episodes, "updates": c.updates,
                        "formation": held.formation, "num_agents": formation.n_slots, "score": eval_score(held.metrics),
                        "eval_episodes": t.eval_episodes, "eval_seed": t.eval_seed, **metric_means(held.metrics)})
        if is_best and self.run is not None:
            self.checkpoint_now(best=True)
        if self.on_eval is not None and self.on_eval(c.frames, score):
            self._pruned = True
        return result

    def _evaluate_mixture(self) -> EvalResult:
        """The held-out evaluation of a mixed run: episode i has seed eval_seed + i and flies the members the
        full training distribution (progress 1) draws for that seed, all in one padded batch."""
        t = self.spec.training
        seeds = torch.arange(t.eval_seed, t.eval_seed + t.eval_episodes, dtype=torch.int64)
        world = self.mixture.world(t.eval_episodes, self.device)
        choices = self.mixture.draw(seeds, 1.0)
        records, _ = rollout(world, self.algo.policy, seeds, choices)
        return EvalResult(
            policy=self.spec.algorithm.kind, scenario="mix", formation="mix", episodes=t.eval_episodes,
            seed=t.eval_seed, energy_model=self.scenario.energy.model, records=records,
            metrics=summarize_records(records), encounters=encounter_summary(records),
            run_id=self.run.id if self.run else None, device=str(world.device),
        )

    def _emit(self, record: dict[str, Any]) -> None:
        record = {**record, "wall_s": round(self.elapsed(), 3)}
        if self.run is not None:
            self.run.append_metrics(record)
        else:
            self.records.append(record)

    def elapsed(self) -> float:
        """Training seconds so far, over every session of this run."""
        since = self.clock() - self._started_at if self._started_at is not None else 0.0
        return self.counters.wall_s + since

    # -- checkpoints ---------------------------------------------------------

    def checkpoint_now(self, *, best: bool = False) -> Path | None:
        """Write and record a checkpoint of the current state (no-op without a run)."""
        if self.run is None:
            return None
        c = self.counters
        if c.last_checkpoint_frame == c.frames:  # this state is on disk already: only repoint
            path = self.run.checkpoint_path(c.frames)
        else:
            persistent = self.write_persistent()
            # the stored counters say that this state is on disk, so a run resumed from it never writes it twice
            previous, c.last_checkpoint_frame = c.last_checkpoint_frame, c.frames
            try:
                tensors, blobs = self.state_tensors()
                blobs |= persistent
                path = self.run.checkpoint_path(c.frames)
                save_checkpoint(
                    path,
                    tensors=tensors,
                    attrs={"kind": TRAINING_CHECKPOINT, "run_id": self.run.id, "step": c.frames,
                           "algo": self.spec.algorithm.kind, "spec_hash": self.run.manifest.get("spec_hash", "")},
                    spec_text=self.spec_text,
                    json_blobs=blobs,
                )
            except BaseException:
                c.last_checkpoint_frame = previous
                raise
        self.run.record_checkpoint(c.frames, path, best=best, score=c.best_score if best else None,
                                   keep_last=self.spec.training.keep_checkpoints)
        self.prune_persistent()
        self.rebuild_metrics_file()
        return path

    def rebuild_metrics_file(self) -> None:
        """Rebuild the run's ``metrics.h5`` from its log; a failure is logged, never fatal (it is derived data)."""
        if self.run is None:
            return
        try:
            rebuild_metrics_h5(self.run)
        except OSError as exc:
            logger.warning("cannot rebuild %s (%s); `ldectl runs reindex` rebuilds it later", self.run.dir / "metrics.h5", exc)

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The whole checkpoint state as named tensors and JSON blobs.

        ``algo/…`` the learner's state (skeleton in blob ``learner``),
        ``policy/…`` the policy alone (blob ``policy``: what an evaluation
        loads), ``rng/…`` every generator, ``world/…`` the tape, and the
        loop's own state (:meth:`loop_state`).
        """
        counters = asdict(self.counters)
        counters["wall_s"] = self.elapsed()
        learner_tensors, learner_blob = split_state(self.algo.state_dict(), "algo")
        policy_tensors, policy_blob = split_state(self.algo.policy.state_dict(), "policy")
        tensors = learner_tensors | policy_tensors | rng_state_tensors(self.generators) | self.tape.state_tensors()
        blobs = {"trainer": counters, "budget": self.budget.model_dump(mode="json"), "learner": learner_blob, "policy": policy_blob}
        loop_tensors, loop_blobs = self.loop_state()
        return tensors | loop_tensors, blobs | loop_blobs

    def load_state(self, checkpoint: Checkpoint) -> None:
        """Restore a checkpoint written by :meth:`checkpoint_now` (same spec)."""
        where = str(checkpoint.path)
        try:
            tensors = checkpoint.tensors
            self.counters = Counters(**checkpoint.json_blobs["trainer"])
            self.counters.last_checkpoint_frame = self.counters.frames  # this state is the checkpoint on disk
            learner = join_state(tensors, checkpoint.json_blobs["learner"])
            self.algo.load_state_dict(_to_device(learner, self.device))
            restore_rng_state(tensors, self.generators)
            self.load_loop_state(checkpoint)
            self._obs = self.tape.restore(tensors)
        except CheckpointError:
            raise
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise CheckpointError(
                f"checkpoint does not fit this experiment: {exc}", where, "resume with the spec that wrote it"
            ) from exc
        if not self.tape.matches(tensors):
            logger.warning("the rebuilt world differs from the checkpointed one (another device?); resume is not exact")


def _to_device(state: Any, device: torch.device) -> Any:
    """``state`` with every module tensor moved to ``device`` (optimiser state follows its parameters on load)."""
    if isinstance(state, torch.Tensor):
        return state.to(device)
    if isinstance(state, dict):
        return {key: _to_device(value, device) for key, value in state.items()}
    return state
