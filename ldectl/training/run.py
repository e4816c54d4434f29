"""A training run from start to end in a registry: pick the learner's loop, train or resume, record the outcome.

The process that trains a run holds the run's writer lock (see
:mod:`ldectl.store.writer_lock`) from before its first write to after its
last, so a second ``train --resume`` of the same run is refused before it
changes anything. A run that ends on a full or read-only disk keeps its last
recorded checkpoint, is marked ``interrupted`` where the disk still allows
it, and the error says which frame it can resume from.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from ldectl.algos.registry import algorithm_entry
from ldectl.errors import CheckpointError, DiskError
from ldectl.sim.threads import ThreadChoice, current_choice
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.loading import spec_label, to_yaml
from ldectl.specs.resolve import inline_specs, spec_from_text
from ldectl.store.checkpoint import Checkpoint, load_checkpoint
from ldectl.store.footprint import remove_replay
from ldectl.store.recovery import rewind_to
from ldectl.store.registry import Registry, Run
from ldectl.training.lifecycle import TrainingLoop, TrainObserver
from ldectl.training.offpolicy import OffPolicyTrainer
from ldectl.training.onpolicy import OnPolicyTrainer
from ldectl.training.valuebased import ValueBasedTrainer

logger = logging.getLogger(__name__)

LOOPS: dict[str, type[TrainingLoop]] = {
    "off-policy": OffPolicyTrainer, "on-policy": OnPolicyTrainer, "value-based": ValueBasedTrainer,
}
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
    warnings: list[str]
    """How a resumed run differs from an exact continuation (e.g. its replay buffer was refilled)."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def train(
    spec: ExperimentSpec | None,
    *,
    registry: Registry,
    resume: str | None = None,
    checkpoint: str | None = None,
    budget: BudgetSpec | None = None,
    device: str | None = None,
    observer: TrainObserver | None = None,
    should_stop: Callable[[], bool] | None = None,
    on_eval: Callable[[int, float], bool] | None = None,
    on_start: Callable[[str], None] | None = None,
    threads: ThreadChoice | None = None,
) -> TrainResult:
    """Train ``spec`` into a new run of ``registry``, or continue run ``resume`` exactly where its last
    checkpoint left it (or, with ``checkpoint="step_N"``, where that older checkpoint left it).

    With ``resume``, ``spec`` must be None (the run's own spec is used) and
    ``budget``, when given, is the new total budget. ``device`` overrides the
    spec's. On ``should_stop()`` the state is checkpointed and the run marked
    ``interrupted``; on an exception it is marked ``failed`` (``interrupted``
    for a full or read-only disk and for KeyboardInterrupt: the run resumes
    from its last checkpoint). A run that finishes drops its replay unless
    ``training.keep_replay``; resuming it later refills an empty buffer, which
    the manifest's ``resume_notes``, the result's ``warnings`` and a logged
    warning say.
    ``on_eval(frames, score)`` is called after each held-out evaluation; when it returns True the run
    stops, checkpointed, as ``pruned``. ``on_start(run_id)`` is called once the run exists, before any training.
    ``threads`` is the thread policy's choice (:func:`ldectl.sim.threads.apply_threads`), recorded in the
    manifest; an ``auto`` choice is re-measured as the run goes on.

    Raises:
        RunBusyError: another process is training the run (nothing is changed).
        DiskError: the registry's disk refused a write; the message names the
            checkpoint the run keeps.
    """
    if checkpoint is not None and resume is None:
        raise ValueError("checkpoint chooses where a resumed run continues; pass resume as well")
    threads = threads or current_choice()
    if resume is not None:
        if spec is not None:
            raise ValueError("resume continues the run's own spec; pass spec=None")
        run = registry.get(resume)
        lock = run.writer_lock().acquire()  # before anything changes: a second resumer leaves the run as it is
        try:
            trainer = _resumed(run, budget=budget, device=device, checkpoint=checkpoint)
        except BaseException:
            lock.release()
            raise
    else:
        if spec is None:
            raise ValueError("pass the experiment spec to train")
        spec = inline_specs(spec)
        run = new_training_run(registry, spec)
        lock = run.writer_lock().acquire()
        try:
            trainer = loop_for(spec)(spec, run=run, device=device, budget=budget)
            trainer.begin()
        except BaseException:
            _mark_ended(run, "failed")
            lock.release()
            raise
    with lock:
        return _train_locked(run, trainer, observer=observer, should_stop=should_stop, on_eval=on_eval, on_start=on_start,
                             threads=threads)


def _train_locked(
    run: Run,
    trainer: TrainingLoop,
    *,
    observer: TrainObserver | None,
    should_stop: Callable[[], bool] | None,
    on_eval: Callable[[int, float], bool] | None = None,
    on_start: Callable[[str], None] | None = None,
    threads: ThreadChoice,
) -> TrainResult:
    trainer.on_eval = on_eval
    if on_start is not None:
        on_start(run.id)
    notes = mark_running(run, trainer, threads)
    try:
        status = trainer.train(should_stop=should_stop, observer=observer, threads=threads)
    except BaseException as exc:
        replacement = mark_failed(run, exc)
        if replacement is exc:
            raise
        raise replacement from exc
    return finish_run(run, trainer, status, notes)


def mark_running(run: Run, trainer: TrainingLoop, threads: ThreadChoice) -> list[dict[str, Any]]:
    """Mark ``run`` running under ``trainer``; returns (and logs) how a resumed run differs from an exact
    continuation (nothing to tell if nothing is left to train)."""
    notes = [note for note in trainer.notes if not trainer.budget_spent()]
    for note in notes:
        logger.warning("%s", note["message"])
    run.update_manifest(
        status="running", budget=trainer.budget.model_dump(mode="json"), device=str(trainer.device),
        num_envs=trainer.spec.training.num_envs, threads=threads.count, threads_source=threads.source,
        **({"resume_notes": [*(run.manifest.get("resume_notes") or []), *notes]} if notes else {}),
    )
    return notes


def mark_failed(run: Run, exc: BaseException) -> BaseException:
    """Record in ``run`` how the exception ``exc`` ended its training; returns the exception to raise.

    A full or read-only disk and KeyboardInterrupt leave the run ``interrupted`` (it resumes from its last
    checkpoint; a disk error then names that checkpoint); anything else marks it ``failed``.
    """
    if isinstance(exc, DiskError):
        return _kept_checkpoint(run, exc)
    _mark_ended(run, "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed")
    return exc


def finish_run(run: Run, trainer: TrainingLoop, status: str, notes: list[dict[str, Any]] | None = None) -> TrainResult:
    """Record how ``trainer`` ended in ``run``'s manifest (a finished run drops its replay unless
    ``training.keep_replay``); the result `train --json` prints."""
    c = trainer.counters
    manifest = run.update_manifest(
        status=status, frames=c.frames, episodes=c.episodes, updates=c.updates, wall_s=round(trainer.elapsed(), 3),
        final_metrics=c.last_eval, best_metrics=c.best_eval, best_step=c.best_frame,
    )
    if status == "finished" and not trainer.spec.training.keep_replay:
        remove_replay(run, by="finish")  # only an unfinished run resumes from its replay
        manifest = run.manifest
    trainer.rebuild_metrics_file()
    return TrainResult(
        run_id=run.id, name=manifest.get("name"), status=status, algo=trainer.spec.algorithm.kind,
        scenario=str(manifest.get("scenario")), formation=str(manifest.get("formation")), seed=trainer.spec.seed,
        frames=c.frames, episodes=c.episodes, updates=c.updates, wall_s=round(trainer.elapsed(), 3),
        best_score=c.best_score, best_step=c.best_frame, final_metrics=c.last_eval, best_metrics=c.best_eval,
        checkpoints=dict(manifest.get("checkpoints") or {}), run_dir=str(run.dir),
        warnings=[note["message"] for note in notes or []],
    )


def _mark_ended(run: Run, status: str) -> None:
    """Record how the run ended, without claiming any work past its last checkpoint (``step`` stays its step)."""
    try:
        run.update_manifest(status=status)
    except Exception:  # the original error matters more than a manifest we cannot write
        logger.exception("cannot mark run %s %s", run.id, status)


def _kept_checkpoint(run: Run, exc: DiskError) -> DiskError:
    """The disk error that ended a training, saying which checkpoint the run keeps (the run is marked
    ``interrupted`` if the disk still takes that write; if not, its free writer lock shows it so)."""
    try:
        run.update_manifest(status="interrupted")
    except CheckpointError:
        pass
    try:
        manifest = run.refresh()
    except CheckpointError:
        manifest = run.manifest
    if (manifest.get("checkpoints") or {}).get("last"):
        kept = f"run {run.id} keeps its checkpoint at frame {manifest.get('step')}; nothing after it was saved"
    else:
        kept = f"run {run.id} has no checkpoint yet"
    return DiskError(f"{exc.what} ({kept})", exc.where, f"{exc.fix}; then continue with `ldectl train --resume {run.id}`")


def new_training_run(registry: Registry, spec: ExperimentSpec, *, run_key: str | None = None) -> Run:
    """A fresh run of ``spec`` (status ``created``, no checkpoint yet): ``train(None, resume=run.id)`` then
    trains it from the start. ``run_key`` ties the run to whatever asked for it (a sweep cell)."""
    spec = inline_specs(spec)
    return registry.new_run(
        spec_text=to_yaml(spec), name=spec.name, algo=spec.algorithm.kind,
        scenario=spec_label(spec.scenario), formation=spec_label(spec.formation), seed=spec.seed, run_key=run_key,
    )


def new_run_for(registry: Registry, spec: ExperimentSpec, **extra: Any) -> Run:
    """A new run of ``registry`` for ``spec`` (``extra``: more manifest fields)."""
    run = new_training_run(registry, spec)
    if extra:
        run.update_manifest(**extra)
    return run


def resume_point(run: Run, checkpoint: str | None = None) -> tuple[ExperimentSpec, Checkpoint | None]:
    """A run's own spec and the checkpoint it continues from: its last recorded one, or ``checkpoint``
    (``best`` or ``step_N``, which becomes the run's ``last``); None when it stopped before its first."""
    spec = spec_from_text(run.spec_text(), str(run.dir / "spec.yaml"))
    if checkpoint is not None and checkpoint != "last":
        return spec, _rewound(run, checkpoint)
    run.discard_unrecorded_checkpoints()
    if not (run.refresh().get("checkpoints") or {}).get("last"):
        return spec, None
    return spec, load_checkpoint(run.resolve_checkpoint("last"), device="cpu")


def stored_budget(spec: ExperimentSpec, checkpoint: Checkpoint) -> BudgetSpec:
    """The budget the run was training to when ``checkpoint`` was written."""
    return BudgetSpec.model_validate(checkpoint.json_blobs.get("budget") or spec.budget.model_dump())


def mark_resumed(run: Run, frames: int) -> None:
    """Records past the checkpoint come from a crash after it; readers drop them at this marker."""
    if any(_frames_of(r) > frames for r in run.read_metrics()):
        run.append_metrics({"kind": "resume", "frames": frames})


def _resumed(run: Run, *, budget: BudgetSpec | None, device: str | None, checkpoint: str | None = None) -> TrainingLoop:
    spec, stored_checkpoint = resume_point(run, checkpoint)
    loop = loop_for(spec)
    if stored_checkpoint is None:  # stopped before its first checkpoint: start again from scratch
        trainer = loop(spec, run=run, device=device, budget=budget)
        trainer.discard_persistent()
        trainer.begin()
    else:
        trainer = loop(spec, run=run, device=device, budget=budget or stored_budget(spec, stored_checkpoint),
                       **loop.resume_options(stored_checkpoint))
        trainer.load_state(stored_checkpoint)
    mark_resumed(run, trainer.counters.frames)
    return trainer


def _frames_of(record: dict[str, Any]) -> int:
    value = record.get("frames", 0)
    return value if isinstance(value, int) and not isinstance(value, bool) else 0


def _rewound(run: Run, which: str) -> Checkpoint:
    """Load the checkpoint ``which`` names (``best`` or ``step_N``) and make it the run's ``last``."""
    checkpoint = load_checkpoint(run.resolve_checkpoint(which), device="cpu")
    step, owner = checkpoint.attrs.get("step"), checkpoint.attrs.get("run_id")
    if owner != run.id or not isinstance(step, int) or isinstance(step, bool):
        raise CheckpointError(f"checkpoint {which} was not written by run {run.id} (run {owner}, step {step})",
                              str(checkpoint.path), "pass a checkpoint of this run")
    counters = checkpoint.json_blobs.get("trainer") or {}
    best_step, best_score = counters.get("best_frame"), counters.get("best_score")
    rewind_to(run, step, best_step=best_step if isinstance(best_step, int) else None,
              best_score=best_score if isinstance(best_score, float | int) else None)
    return checkpoint
