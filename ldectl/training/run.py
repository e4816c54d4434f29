"""A training run from start to end in a registry: pick the learner's loop, train or resume, record the outcome."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from ldectl.algos.registry import algorithm_entry
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.loading import spec_label, to_yaml
from ldectl.specs.resolve import inline_specs, spec_from_text
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry, Run
from ldectl.training.lifecycle import TrainingLoop, TrainObserver
from ldectl.training.offpolicy import OffPolicyTrainer
from ldectl.training.valuebased import ValueBasedTrainer

logger = logging.getLogger(__name__)

LOOPS: dict[str, type[TrainingLoop]] = {"off-policy": OffPolicyTrainer, "value-based": ValueBasedTrainer}
"""The training loops by the name a learner's registry entry gives (``AlgorithmEntry.loop``)."""


def loop_for(spec: ExperimentSpec) -> type[TrainingLoop]:
    """The loop class that trains ``spec.algorithm``."""
    return LOOPS[algorithm_entry(spec.algorithm.kind).loop]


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
    registry: Registry,
    resume: str | None = None,
    budget: BudgetSpec | None = None,
    device: str | None = None,
    observer: TrainObserver | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> TrainResult:
    """Train ``spec`` into a new run of ``registry``, or continue run ``resume`` exactly where its last
    checkpoint left it.

    With ``resume``, ``spec`` must be None (the run's own spec is used) and
    ``budget``, when given, is the new total budget. ``device`` overrides the
    spec's. On ``should_stop()`` the state is checkpointed and the run marked
    ``interrupted``; on an exception it is marked ``failed``.
    """
    if resume is not None:
        if spec is not None:
            raise ValueError("resume continues the run's own spec; pass spec=None")
        run = registry.get(resume)
        trainer = _resumed(run, budget=budget, device=device)
    else:
        if spec is None:
            raise ValueError("pass the experiment spec to train")
        spec = inline_specs(spec)
        run = registry.new_run(
            spec_text=to_yaml(spec), name=spec.name, algo=spec.algorithm.kind,
            scenario=spec_label(spec.scenario), formation=spec_label(spec.formation), seed=spec.seed,
        )
        trainer = loop_for(spec)(spec, run=run, device=device, budget=budget)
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


def _resumed(run: Run, *, budget: BudgetSpec | None, device: str | None) -> TrainingLoop:
    spec = spec_from_text(run.spec_text(), str(run.dir / "spec.yaml"))
    loop = loop_for(spec)
    run.discard_unrecorded_checkpoints()
    pointers = run.refresh().get("checkpoints") or {}
    if not pointers.get("last"):  # stopped before its first checkpoint: start again from scratch
        trainer = loop(spec, run=run, device=device, budget=budget)
        trainer.discard_persistent()
        trainer.begin()
        frames = 0
    else:
        checkpoint = load_checkpoint(run.resolve_checkpoint("last"), device="cpu")
        stored = BudgetSpec.model_validate(checkpoint.json_blobs.get("budget") or spec.budget.model_dump())
        trainer = loop(spec, run=run, device=device, budget=budget or stored, **loop.resume_options(checkpoint))
        trainer.load_state(checkpoint)
        frames = trainer.counters.frames
    # Records past the checkpoint come from a crash after it; readers drop them at this marker.
    if any(int(r.get("frames", 0)) > frames for r in run.read_metrics()):
        run.append_metrics({"kind": "resume", "frames": frames})
    return trainer
