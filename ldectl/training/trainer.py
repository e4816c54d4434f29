"""The trainer: one loop over the batched world that serves every off-policy learner.

Glossary (the words every schedule and log record uses):

- **frame**: one environment step of one environment slot. A batched world
  step advances all B = ``num_envs`` slots, so it is B frames. Budgets
  (``--steps``), warm-up, noise decay, ``eval_every``, ``checkpoint_every``
  and ``log_every`` count frames.
- **env step**: one call of ``World.step``, i.e. B frames at once.
- **episode**: one slot from its reset until it is done (all drones held
  their slots) or truncated (T_max). Slots finish at different times and are
  reset on their own with fresh training seeds, so episodes overlap.
- **update**: one gradient step of the learner (critics, actor, soft target
  update) on one minibatch sampled from the replay buffer.
- **eval**: a held-out evaluation of the current policy without noise on
  ``eval_episodes`` episodes with seeds ``eval_seed + i``, run as one batch by
  :func:`ldectl.evaluation.runner.evaluate`. Its **score** is
  ``completion_rate − collision_rate`` (means over the episodes); the
  checkpoint with the highest score so far is ``best``.

One loop iteration: act (uniform random actions during warm-up, then the
actor plus decaying Gaussian noise) → ``World.step`` → store the B transitions
(terminated = done and not truncated) → log and reset the finished slots →
updates at the configured ratio → an ``update`` record, an eval, a checkpoint
when their frame counts come due. Interrupts are honoured between iterations.

Exact resume. A checkpoint holds the learner (networks, targets, Adam
state), every RNG state, the counters and, instead of the world's private
tensors, each slot's episode seed and the actions it has executed since its
last reset: every episode of the simulator is a pure function of its seed
and its actions, so replaying those actions rebuilds the world bit for bit.
The replay buffer is kept beside the checkpoints as write-once segments (see
:class:`ReplaySegments`) rather than inside each one, so a checkpoint costs
the megabytes of the learner, not the gigabytes of the buffer.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from ldectl.algos.maddpg_family import build_policy
from ldectl.algos.registry import build_algorithm
from ldectl.envs.building import resolve_device, resolve_specs
from ldectl.errors import CheckpointError, SpecError
from ldectl.evaluation.runner import EvalResult, evaluate
from ldectl.nn.actor import Policy
from ldectl.sim import World
from ldectl.sim.hashing import SEED_MAX
from ldectl.sim.types import Observation
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.loading import parse_yaml_text, spec_label, to_yaml
from ldectl.store.checkpoint import (
    Checkpoint,
    load_checkpoint,
    restore_rng_state,
    rng_state_tensors,
    save_checkpoint,
    unflatten_state,
)
from ldectl.store.registry import Run
from ldectl.training.exploration import NoiseSchedule, mix_uniform_actions, uniform_actions
from ldectl.training.replay import ReplayBuffer

logger = logging.getLogger(__name__)

CHECKPOINT_KIND = "training"
# Independent random streams drawn from the experiment seed.
STREAM_INIT, STREAM_EXPLORE, STREAM_REPLAY = 1, 2, 3
SEEDS_PER_EXPERIMENT = 2**32  # training episode seeds of experiment s: offset + s·2^32 + k


def derive_seed(seed: int, stream: int) -> int:
    """A 63-bit seed for one random stream of an experiment."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def eval_score(metrics: dict[str, dict[str, Any]]) -> float:
    """The score that picks ``best``: completion rate − collision rate (means over eval episodes)."""
    completion = metrics.get("completion_rate", {}).get("mean")
    collision = metrics.get("collision_rate", {}).get("mean")
    return float(completion or 0.0) - float(collision or 0.0)


def metric_means(metrics: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """``{key: mean}`` of an evaluation's summaries (None where undefined)."""
    out: dict[str, float | None] = {}
    for key, summary in metrics.items():
        mean = summary.get("mean")
        out[key] = float(mean) if mean is not None and math.isfinite(mean) else None
    return out


# ---------------------------------------------------------------------------
# state that is not a tensor


@dataclass
class Counters:
    """Everything the loop counts; stored as JSON in each checkpoint (floats round-trip exactly)."""

    frames: int = 0
    env_steps: int = 0
    episodes: int = 0
    episodes_started: int = 0
    updates: int = 0
    update_credit: float = 0.0
    next_eval: int = 0
    next_checkpoint: int = 0
    next_log: int = 0
    best_score: float | None = None
    best_frame: int | None = None
    last_eval_frame: int | None = None
    last_checkpoint_frame: int | None = None
    loss_sums: dict[str, float] = field(default_factory=dict)
    loss_count: int = 0
    recent: list[list[float]] = field(default_factory=list)  # [swarm reward, completion, collision] of recent episodes
    last_eval: dict[str, float | None] | None = None
    best_eval: dict[str, float | None] | None = None
    wall_s: float = 0.0


@dataclass(frozen=True)
class ProgressSnapshot:
    """What a progress display shows; ``done``/``total`` count frames or episodes (``unit``)."""

    unit: str
    done: int
    total: int
    frames: int
    episodes: int
    swarm_reward: float | None
    completion: float | None
    collision: float | None
    best_score: float | None


class TrainObserver(Protocol):
    """Receives progress (the CLI's rich bar is one; tests pass none)."""

    def start(self, snapshot: ProgressSnapshot) -> None: ...

    def update(self, snapshot: ProgressSnapshot) -> None: ...

    def stop(self) -> None: ...


# ---------------------------------------------------------------------------
# replay persistence


class ReplaySegments:
    """The replay buffer on disk: write-once segment files under ``<run>/replay/``.

    Transitions are numbered in the order they were added (global index g;
    the ring keeps the newest ``size`` of them, g at slot g mod capacity). At
    each checkpoint the transitions added since the previous one are written
    as ``seg_<first g>.h5`` (checkpoint format, own content hash), and the
    checkpoint lists the segments that cover the ring's window with their
    hashes. Resuming reads the listed segments, checks the hashes and puts
    every transition back at its slot, so the buffer is restored exactly.
    Segments that fall wholly out of the newest checkpoint's window are deleted.
    """

    def __init__(self, folder: Path, run_id: str) -> None:
        self.folder = folder
        self.run_id = run_id
        self.segments: list[dict[str, Any]] = []  # {"name", "sha256", "start", "count"}
        self.total_added = 0

    def write(self, replay: ReplayBuffer, total_added: int) -> dict[str, Any]:
        """Write the transitions not yet on disk; returns the blob the checkpoint stores."""
        window_start = total_added - len(replay)
        written_to = self.segments[-1]["start"] + self.segments[-1]["count"] if self.segments else 0
        first = max(written_to, window_start)
        if total_added > first:
            state = replay.state_tensors()
            slots = torch.arange(first, total_added) % replay.capacity
            rows = {key: value[slots.to(value.device)] for key, value in state.items() if key.startswith("data/")}
            name = f"seg_{first}.h5"
            self.folder.mkdir(parents=True, exist_ok=True)
            digest = save_checkpoint(
                self.folder / name,
                tensors=rows,
                attrs={"kind": "replay-segment", "run_id": self.run_id, "start": first, "count": total_added - first},
                spec_text="",
            )
            self.segments.append({"name": name, "sha256": digest, "start": first, "count": total_added - first})
        self.segments = [s for s in self.segments if s["start"] + s["count"] > window_start]
        self.total_added = total_added
        return {"total_added": total_added, "segments": list(self.segments)}

    def prune(self) -> None:
        """Delete segment files no longer listed (wholly outside the newest window)."""
        keep = {s["name"] for s in self.segments}
        for path in self.folder.glob("seg_*.h5"):
            if path.name not in keep:
                path.unlink(missing_ok=True)

    def restore(self, replay: ReplayBuffer, blob: dict[str, Any]) -> None:
        """Fill ``replay`` from the segments ``blob`` lists; stray newer segments are deleted."""
        self.segments = [dict(s) for s in blob["segments"]]
        self.total_added = int(blob["total_added"])
        listed = {s["name"] for s in self.segments}
        for path in self.folder.glob("seg_*.h5"):  # written after the checkpoint by a run that then crashed
            if path.name not in listed and int(path.stem.split("_")[1]) >= self.total_added:
                path.unlink(missing_ok=True)
        size = min(self.total_added, replay.capacity)
        window_start = self.total_added - size
        parts: dict[str, list[torch.Tensor]] = {}
        for seg in self.segments:
            ckpt = load_checkpoint(self.folder / seg["name"])
            if ckpt.content_sha256 != seg["sha256"]:
                raise CheckpointError(
                    "replay segment does not match its checkpoint", str(ckpt.path), "resume from an older checkpoint"
                )
            skip = max(window_start - seg["start"], 0)
            for key, value in ckpt.tensors.items():
                parts.setdefault(key, []).append(value[skip:])
        rows = {key: torch.cat(values) for key, values in parts.items()}
        # slot s holds the transition g ≡ s (mod capacity) of the window [window_start, total_added)
        slots = torch.arange(size)
        order = (slots - window_start) % replay.capacity
        state = {key: value[order] for key, value in rows.items()}
        if not state:  # nothing stored yet: take the empty layout from the buffer itself
            state = {key: value for key, value in replay.state_tensors().items() if key.startswith("data/")}
        state |= {
            "position": torch.tensor(self.total_added % replay.capacity),
            "size": torch.tensor(size),
            "capacity": torch.tensor(replay.capacity),
        }
        replay.load_state_tensors(state)


# ---------------------------------------------------------------------------
# the trainer


class Trainer:
    """World, learner, replay buffer, generators and counters of one training run.

    ``spec`` must have inline scenario and formation models (see
    :func:`resolve_experiment_specs`). ``run`` (optional) receives metrics
    records and checkpoints; without it, records collect in :attr:`records`
    and nothing is written. ``budget`` overrides ``spec.budget`` (a resumed
    run's new total). The replay buffer holds ``min(buffer_size, transitions
    the budget can produce)`` unless ``replay_capacity`` is given (a resumed
    run keeps the capacity it started with).
    """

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
        spec = resolve_experiment_specs(spec)
        self.spec = spec
        self.spec_text = to_yaml(spec)
        self.scenario, self.formation = spec.scenario, spec.formation
        self.run = run
        self.budget = budget or spec.budget
        self.clock = clock
        self.device = resolve_device(device or spec.device)
        t, drone, obs_spec = spec.training, self.scenario.drone, self.scenario.observation

        self.world = World(self.scenario, self.formation, t.num_envs, device=self.device)
        b, n, a = t.num_envs, self.world.num_agents, self.world.action_dims
        self.algo = build_algorithm(
            spec.algorithm, drone, obs_spec, n, self.device, seed=derive_seed(spec.seed, STREAM_INIT),
            dt=self.scenario.episode.dt,
        )
        self.replay_capacity = replay_capacity or budget_capacity(spec, self.budget, self.world.max_steps)
        self.replay = ReplayBuffer(
            self.replay_capacity,
            num_agents=n,
            action_dims=a,
            max_neighbours=obs_spec.max_neighbours,
            max_obstacles=obs_spec.max_obstacles,
            device=self.device,
        )
        self.generators = {
            "explore": torch.Generator().manual_seed(derive_seed(spec.seed, STREAM_EXPLORE)),
            "replay": torch.Generator().manual_seed(derive_seed(spec.seed, STREAM_REPLAY)),
        }
        self.noise = NoiseSchedule.from_spec(t)
        self.counters = Counters(next_eval=t.eval_every, next_checkpoint=t.checkpoint_every, next_log=t.log_every)
        self.records: list[dict[str, Any]] = []
        self.segments = ReplaySegments(run.dir / "replay", run.id) if run is not None else None
        # actions each slot has executed since its last reset: what rebuilds the world on resume
        self._history = torch.zeros(b, self.world.max_steps, n, a, device=self.device, dtype=self.world.dtype)
        self._episode_steps = torch.zeros(b, dtype=torch.int64, device=self.device)
        self._slots = torch.arange(b, device=self.device)
        self._own_credit = getattr(spec.algorithm, "local_reward", "shared") == "own"
        self._obs: Observation | None = None
        self._started_at: float | None = None

    # -- setup ---------------------------------------------------------------

    def begin(self) -> None:
        """Start every slot's first episode (a fresh run)."""
        self._obs = self.world.reset(self._take_seeds(self.world.num_envs))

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

    def train(self, *, should_stop: Callable[[], bool] | None = None, observer: TrainObserver | None = None) -> str:
        """Run until the budget is spent (``"finished"``) or ``should_stop()`` (``"interrupted"``).

        Either way the state is checkpointed at the end (when a run is attached).
        """
        if self._obs is None:
            raise RuntimeError("call begin() or load_state() before train()")
        stop = should_stop or (lambda: False)
        self._started_at = self.clock()
        if observer is not None:
            observer.start(self.snapshot())
        try:
            status = "finished"
            while not self.budget_spent():
                self.iteration()
                if observer is not None:
                    observer.update(self.snapshot())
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

    def iteration(self) -> None:
        """One batched env step, its bookkeeping, and whatever updates, logs, evals and checkpoints come due."""
        c, t = self.counters, self.spec.training
        obs = self._obs
        assert obs is not None
        b = self.world.num_envs
        # collect
        if c.frames < t.warmup_steps:
            shape = (b, self.world.num_agents)
            drawn = uniform_actions(shape, self.scenario.drone, self.generators["explore"], self.device)
            actions = self.algo.action_space.clip(drawn)
        else:
            actions = self.algo.act(obs, self.noise.std(c.frames), self.generators["explore"])
            if t.random_action_prob > 0.0:
                actions = mix_uniform_actions(
                    actions, t.random_action_prob, self.scenario.drone, self.generators["explore"], self.algo.action_space
                )
        actions = actions.to(self.world.dtype)
        self._history[self._slots, self._episode_steps] = actions
        result = self.world.step(actions)
        rewards = result.credit_reward if self._own_credit else result.reward
        self.replay.add(obs, actions, rewards, result.team_reward, result.obs, result.done & ~result.truncated)
        self._episode_steps += 1
        c.frames += b
        c.env_steps += 1
        done = result.done
        if bool(done.any()):
            self._finish_episodes(done)
            self._obs = self.world.observe()
        else:
            self._obs = result.obs

        # update
        if c.frames >= t.warmup_steps and len(self.replay) >= self.spec.algorithm.batch_size:
            c.update_credit += t.updates_per_step
            while c.update_credit >= 1.0:
                c.update_credit -= 1.0
                stats = self.algo.update(self.replay.sample(self.spec.algorithm.batch_size, self.generators["replay"]))
                c.updates += 1
                c.loss_count += 1
                for key, value in stats.items():
                    c.loss_sums[key] = c.loss_sums.get(key, 0.0) + value

        # log, evaluate, checkpoint
        if c.frames >= c.next_log:
            self._log_updates()
            c.next_log += t.log_every * max(1, (c.frames - c.next_log) // t.log_every + 1)
        if c.frames >= c.next_eval:
            self.evaluate_now()
            c.next_eval += t.eval_every * max(1, (c.frames - c.next_eval) // t.eval_every + 1)
        if c.frames >= c.next_checkpoint:
            if c.last_checkpoint_frame != c.frames:
                self.checkpoint_now()
            c.next_checkpoint += t.checkpoint_every * max(1, (c.frames - c.next_checkpoint) // t.checkpoint_every + 1)

    def _finish_episodes(self, done: torch.Tensor) -> None:
        """Log the episodes that ended with this step and start new ones in their slots."""
        c = self.counters
        metrics = self.world.finished_metrics(done)
        k = int(done.sum())
        n = self.world.num_agents
        drone_reward = metrics["episode_reward"].cpu()
        completion = metrics["completion_rate"].cpu()
        collision = metrics["collision_rate"].cpu()
        c.episodes += k
        for row in zip((drone_reward * n).tolist(), completion.tolist(), collision.tolist(), strict=True):
            c.recent.append(list(row))
        del c.recent[: max(0, len(c.recent) - self.spec.training.num_envs)]
        self._emit(
            {
                "kind": "train",
                "frames": c.frames,
                "episodes": c.episodes,
                "batch_episodes": k,
                "swarm_reward": float(drone_reward.mean()) * n,
                "drone_reward": float(drone_reward.mean()),
                "completion_rate": float(completion.mean()),
                "collision_rate": float(collision.mean()),
                "episode_steps": float(metrics["steps"].double().mean()),
                "noise_std": self.noise.std(c.frames) if c.frames >= self.spec.training.warmup_steps else None,
            }
        )
        self.world.reset_at(done, self._take_seeds(k))
        self._episode_steps[done] = 0

    def _log_updates(self) -> None:
        c = self.counters
        if c.loss_count == 0:
            return
        record: dict[str, Any] = {"kind": "update", "frames": c.frames, "episodes": c.episodes, "updates": c.updates}
        record |= {key: value / c.loss_count for key, value in c.loss_sums.items()}
        record["replay_size"] = len(self.replay)
        self._emit(record)
        c.loss_sums, c.loss_count = {}, 0

    def evaluate_now(self) -> EvalResult:
        """Held-out evaluation of the current policy; a new best score writes the ``best`` checkpoint."""
        c, t = self.counters, self.spec.training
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
        if is_best and self.run is not None:
            self.checkpoint_now(best=True)
        return result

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
        if self.run is None or self.segments is None:
            return None
        c = self.counters
        if c.last_checkpoint_frame == c.frames:  # this state is on disk already: only repoint
            path = self.run.checkpoint_path(c.frames)
        else:
            replay_blob = self.segments.write(self.replay, self._total_added())
            tensors, blobs = self.state_tensors()
            blobs["replay"] = replay_blob
            path = self.run.checkpoint_path(c.frames)
            save_checkpoint(
                path,
                tensors=tensors,
                attrs={"kind": CHECKPOINT_KIND, "run_id": self.run.id, "step": c.frames, "algo": self.spec.algorithm.kind,
                       "spec_hash": self.run.manifest.get("spec_hash", "")},
                spec_text=self.spec_text,
                json_blobs=blobs,
            )
            c.last_checkpoint_frame = c.frames
        self.run.record_checkpoint(c.frames, path, best=best, score=c.best_score if best else None,
                                   keep_last=self.spec.training.keep_checkpoints)
        self.segments.prune()
        return path

    def _total_added(self) -> int:
        return self.counters.frames  # every frame adds one transition

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Everything but the replay buffer, as named tensors and JSON blobs."""
        counters = asdict(self.counters)
        counters["wall_s"] = self.elapsed()
        tensors: dict[str, torch.Tensor] = {f"algo/{k}": v for k, v in self.algo.state_tensors().items()}
        tensors |= {f"policy/{k}": v for k, v in self.algo.policy_state().items()}
        tensors |= rng_state_tensors(self.generators)
        tensors |= {
            "world/history": self._history,
            "world/episode_steps": self._episode_steps,
            "world/seeds": self.world.seeds,
            "world/positions": self.world.positions,
            "world/velocities": self.world.velocities,
        }
        blobs = {"trainer": counters, "budget": self.budget.model_dump(mode="json"), "replay_capacity": self.replay_capacity}
        return tensors, blobs

    def load_state(self, checkpoint: Checkpoint) -> None:
        """Restore a checkpoint written by :meth:`checkpoint_now` (same spec), replay included."""
        where = str(checkpoint.path)
        try:
            tensors = checkpoint.tensors
            self.counters = Counters(**checkpoint.json_blobs["trainer"])
            learner = {k[len("algo/") :]: v.to(self.device) for k, v in tensors.items() if k.startswith("algo/")}
            self.algo.load_state_tensors(learner)
            restore_rng_state(tensors, self.generators)
            if self.segments is not None:
                self.segments.restore(self.replay, checkpoint.json_blobs["replay"])
            self._history.copy_(tensors["world/history"])
            self._episode_steps.copy_(tensors["world/episode_steps"])
            self._replay_world(tensors["world/seeds"])
        except CheckpointError:
            raise
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise CheckpointError(
                f"checkpoint does not fit this experiment: {exc}", where, "resume with the spec that wrote it"
            ) from exc
        if not (torch.equal(self.world.positions.cpu(), tensors["world/positions"].cpu())
                and torch.equal(self.world.velocities.cpu(), tensors["world/velocities"].cpu())):
            logger.warning("the rebuilt world differs from the checkpointed one (another device?); resume is not exact")

    def _replay_world(self, seeds: torch.Tensor) -> None:
        """Rebuild the world: reset every slot with its seed and re-fly its recorded actions.

        Slot i has flown s_i steps of its episode; with T = max s_i, slot i is
        reset at replay step T − s_i and then follows its history, so every
        slot ends where it was (earlier steps of a slot are overwritten by its reset).
        """
        steps = self._episode_steps
        total = int(steps.max()) if steps.numel() else 0
        start = total - steps
        self.world.reset(seeds.cpu())
        for k in range(total):
            starting = start == k
            if k > 0 and bool(starting.any()):
                self.world.reset_at(starting, seeds.cpu()[starting.cpu()])
            index = k - start
            actions = self._history[self._slots, index.clamp_min(0)]
            actions = actions * (index >= 0).to(actions.dtype)[:, None, None]
            self.world.step(actions)
        fresh = steps == 0
        if total > 0 and bool(fresh.any()):
            self.world.reset_at(fresh, seeds.cpu()[fresh.cpu()])
        self._obs = self.world.observe()


# ---------------------------------------------------------------------------
# specs and policies


def budget_capacity(spec: ExperimentSpec, budget: BudgetSpec, max_steps: int) -> int:
    """Replay slots worth allocating: ``buffer_size``, but never more than the budget can fill
    (the buffer is preallocated, so a short run should not reserve gigabytes)."""
    if budget.steps is not None:
        most = budget.steps + spec.training.num_envs  # the last batched step may overshoot
    else:
        most = ((budget.episodes or 0) + spec.training.num_envs) * max_steps
    return max(1, min(spec.algorithm.buffer_size, most))


def resolve_experiment_specs(spec: ExperimentSpec) -> ExperimentSpec:
    """``spec`` with its scenario and formation loaded inline, so a run's spec.yaml is self-contained."""
    if not isinstance(spec.scenario, str) and not isinstance(spec.formation, str) and spec.scenario.name and spec.formation.name:
        return spec
    scenario, formation = resolve_specs(spec.scenario, spec.formation)
    if getattr(scenario, "name", None) is None:
        label = spec_label(spec.scenario) if isinstance(spec.scenario, str) else f"{scenario.kind}-scenario"
        scenario = scenario.model_copy(update={"name": label})
    if getattr(formation, "name", None) is None:
        label = spec_label(spec.formation) if isinstance(spec.formation, str) else f"{formation.kind}-{formation.n_slots}"
        formation = formation.model_copy(update={"name": label})
    return spec.model_copy(update={"scenario": scenario, "formation": formation})


def spec_from_text(text: str, where: str) -> ExperimentSpec:
    """The experiment spec stored in a run or a checkpoint."""
    try:
        return ExperimentSpec.model_validate(parse_yaml_text(text, where))
    except Exception as exc:  # a spec this ldectl cannot read: the file is damaged or from another version
        raise CheckpointError(f"stored experiment spec is unreadable: {exc}", where, "retrain the run") from exc


def load_policy(path: Path, *, device: str | torch.device = "cpu") -> tuple[Policy, ExperimentSpec, Checkpoint]:
    """The trained policy (encoder + actor) of a training checkpoint, rebuilt from the spec inside it.

    Raises:
        CheckpointError: a damaged file, or not a training checkpoint.
    """
    checkpoint = load_checkpoint(path)
    where = str(path)
    if checkpoint.attrs.get("kind") != CHECKPOINT_KIND:
        kind = checkpoint.attrs.get("kind")
        raise CheckpointError(f"not a training checkpoint (kind {kind!r})", where, "pass a run's checkpoint")
    spec = resolve_experiment_specs(spec_from_text(checkpoint.spec_text, where))
    policy = build_policy(spec.algorithm, spec.scenario.drone, spec.scenario.observation, device)
    try:
        policy.load_state_dict(unflatten_state("policy", checkpoint.tensors), strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"policy tensors do not fit the stored spec: {exc}", where, "retrain the run") from exc
    policy.eval()
    return policy.to(device), spec, checkpoint


# ---------------------------------------------------------------------------
# a run from start to end


@dataclass
class TrainResult:
    """How a `train` call ended; :meth:`to_json` is the `train --json` object (without schema_version)."""

    run_id: str
    name: str | None
    status: str
    algo: str
    scenario: str
    formation: str
    seed: int
    frames: int
    episodes: int
    updates: int
    wall_s: float
    best_score: float | None
    best_step: int | None
    final_metrics: dict[str, float | None] | None
    best_metrics: dict[str, float | None] | None
    checkpoints: dict[str, str | None]
    run_dir: str

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def train(
    spec: ExperimentSpec | None,
    *,
    registry: Any,
    resume: str | None = None,
    budget: BudgetSpec | None = None,
    device: str | None = None,
    observer: TrainObserver | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> TrainResult:
    """Train ``spec`` into a new run of ``registry`` (a :class:`~ldectl.store.registry.Registry`),
    or continue run ``resume`` exactly where its last checkpoint left it.

    With ``resume``, ``spec`` must be None (the run's own spec is used) and
    ``budget``, when given, is the new total budget. ``device`` overrides the
    spec's. On ``should_stop()`` the state is checkpointed and the run marked
    ``interrupted``; on an exception it is marked ``failed``.
    """
    if resume is not None:
        if spec is not None:
            raise ValueError("resume continues the run's own spec; pass spec=None")
        run = registry.get(resume)
        trainer = _resumed_trainer(run, budget=budget, device=device)
    else:
        if spec is None:
            raise ValueError("pass the experiment spec to train")
        spec = resolve_experiment_specs(spec)
        run = registry.new_run(
            spec_text=to_yaml(spec), name=spec.name, algo=spec.algorithm.kind,
            scenario=spec_label(spec.scenario), formation=spec_label(spec.formation), seed=spec.seed,
        )
        trainer = Trainer(spec, run=run, device=device, budget=budget)
        trainer.begin()
    run.update_manifest(
        status="running", budget=trainer.budget.model_dump(mode="json"), device=str(trainer.device),
        num_envs=trainer.spec.training.num_envs,
    )
    try:
        status = trainer.train(should_stop=should_stop, observer=observer)
    except BaseException:
        try:
            run.update_manifest(status="failed", step=trainer.counters.frames)
        except Exception:  # the original error matters more than a manifest we cannot write
            logger.exception("cannot mark run %s failed", run.id)
        raise
    c = trainer.counters
    manifest = run.update_manifest(
        status=status, frames=c.frames, episodes=c.episodes, updates=c.updates, wall_s=round(trainer.elapsed(), 3),
        final_metrics=c.last_eval, best_metrics=c.best_eval, best_step=c.best_frame,
    )
    return TrainResult(
        run_id=run.id, name=manifest.get("name"), status=status, algo=trainer.spec.algorithm.kind,
        scenario=str(manifest.get("scenario")), formation=str(manifest.get("formation")), seed=trainer.spec.seed,
        frames=c.frames, episodes=c.episodes, updates=c.updates, wall_s=round(trainer.elapsed(), 3),
        best_score=c.best_score, best_step=c.best_frame, final_metrics=c.last_eval, best_metrics=c.best_eval,
        checkpoints=dict(manifest.get("checkpoints") or {}), run_dir=str(run.dir),
    )


def _resumed_trainer(run: Run, *, budget: BudgetSpec | None, device: str | None) -> Trainer:
    spec = spec_from_text(run.spec_text(), str(run.dir / "spec.yaml"))
    run.discard_unrecorded_checkpoints()
    pointers = run.refresh().get("checkpoints") or {}
    if not pointers.get("last"):  # stopped before its first checkpoint: start again from scratch
        trainer = Trainer(spec, run=run, device=device, budget=budget)
        for path in (run.dir / "replay").glob("seg_*.h5"):
            path.unlink()
        trainer.begin()
        frames = 0
    else:
        checkpoint = load_checkpoint(run.resolve_checkpoint("last"), device="cpu")
        stored = BudgetSpec.model_validate(checkpoint.json_blobs.get("budget") or spec.budget.model_dump())
        capacity = checkpoint.json_blobs.get("replay_capacity")
        trainer = Trainer(spec, run=run, device=device, budget=budget or stored, replay_capacity=capacity)
        trainer.load_state(checkpoint)
        frames = trainer.counters.frames
    # Records past the checkpoint come from a crash after it; readers drop them at this marker.
    if any(int(r.get("frames", 0)) > frames for r in run.read_metrics()):
        run.append_metrics({"kind": "resume", "frames": frames})
    return trainer


# ---------------------------------------------------------------------------
# evaluating a run (the `eval RUN_ID` side)


def resolve_run_policy(
    name: str,
    *,
    registry: Path | str | None = None,
    checkpoint: str = "best",
    device: str | torch.device = "cpu",
    controllers: list[str] | None = None,
) -> tuple[RunPolicy, ExperimentSpec, Run]:
    """The policy of run ``name`` (id or label) at its ``best`` or ``last`` checkpoint.

    Raises:
        RunNotFoundError: no such run (or no registry at all).
        CheckpointError: the checkpoint is missing, damaged or not a training checkpoint.
    """
    from ldectl.errors import RunNotFoundError
    from ldectl.store.registry import Registry

    reg = Registry(registry)
    if not (reg.root / "FORMAT").is_file():
        known = f"controllers are {', '.join(controllers)}; " if controllers else ""
        raise RunNotFoundError(f"run or controller '{name}' not found", f"{known}no registry at {reg.root}",
                               "train a run first, or pass --registry DIR")
    run = reg.get(name)
    policy, spec, _ = load_policy(run.resolve_checkpoint(checkpoint), device=device)  # type: ignore[arg-type]
    return RunPolicy(policy, run.id), spec, run


class RunPolicy:
    """A run's trained policy as the evaluation runner flies it: checks the world it is attached to."""

    def __init__(self, policy: Policy, run_id: str) -> None:
        self.policy = policy
        self.name = run_id

    def attach(self, world: World) -> None:
        dims = self.policy.action_space.dims
        if world.action_dims != dims:
            raise SpecError(
                f"run {self.name} flies {dims}-D actions", f"the scenario's drones take {world.action_dims}-D actions",
                f"evaluate on a scenario with drone.action_dims: {dims}",
            )

    @torch.no_grad()
    def __call__(self, obs: Observation) -> torch.Tensor:
        return self.policy(obs)


def record_run_eval(run: Run, result: EvalResult, *, random: bool, checkpoint: str) -> str:
    """Store an evaluation's per-episode records under ``run`` and list them in its manifest."""
    from ldectl.evaluation.runner import write_eval_records

    eval_id, path = run.new_eval_path()
    write_eval_records(path, result)
    run.record_eval(eval_id, path, {
        "scenario": result.scenario, "formation": result.formation, "episodes": result.episodes, "seed": result.seed,
        "random": random, "checkpoint": checkpoint, "summary": metric_means(result.metrics),
    })
    return eval_id
