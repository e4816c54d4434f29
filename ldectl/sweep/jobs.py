"""Sweep jobs: what one worker runs, and how it runs it.

A :class:`CellJob` is plain data (it is pickled into a SLURM job and into a
local worker process): the registry, the run key, the resolved experiment
and the evaluations to fly. Cells whose experiments are identical (the
ablation's preset A and the comparison's LDE-MADDPG on the same scenario and
seed) share one run and so one job, with the union of their evaluation
plans. A job holds one run today; several seeds of one cell could later be
packed into one job by giving it several runs.

:func:`run_job` is the worker: it finds the run by its key (or creates it),
takes the run's worker lock (``<run>/.worker.lock``, an ``flock``: held
exactly as long as the worker lives, so a killed worker never leaves a
stale lock), trains or resumes the run exactly where its last checkpoint
left it, then flies each planned evaluation not yet stored under the run.
A stop request (a signal) ends the training with a checkpoint and the job
reports ``interrupted``; rerunning the job continues it.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ldectl.specs.cells import Cell, PlannedEval
from ldectl.specs.loading import to_yaml

logger = logging.getLogger(__name__)

WORKER_LOCK = ".worker.lock"
"""The file in a run folder a sweep worker holds an exclusive ``flock`` on while it works on the run."""


@dataclass
class CellJob:
    """One run to train and evaluate: everything a worker needs, as plain data."""

    registry: str
    run_key: str
    label: str
    spec_text: str
    cells: list[str]
    evals: list[PlannedEval]
    threads: int = 1

    def describe(self) -> dict[str, Any]:
        return {"label": self.label, "run_key": self.run_key, "cells": self.cells, "evals": [e.to_json() for e in self.evals]}


@dataclass
class JobOutcome:
    """How a job ended: ``finished``, ``interrupted``, ``failed`` or ``busy`` (another worker holds the run)."""

    label: str
    outcome: str
    run_id: str | None = None
    trained: str | None = None  # "started" (a new run), "resumed" (an existing run trained on) or None (trained already)
    evaluated: list[str] = field(default_factory=list)
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "outcome": self.outcome, "run_id": self.run_id, "trained": self.trained,
                "evaluated": self.evaluated, "error": self.error}


def run_key(cell: Cell, sweep: str) -> str:
    """The run key of a cell: its sweep and the hash in its label, so identical experiments share a run."""
    return f"sweep:{sweep}:{cell.label.rsplit('.', 1)[-1]}"


def jobs_for(cells: Sequence[Cell], sweep: str, registry: Path | str, threads: int) -> list[CellJob]:
    """One job per distinct experiment among ``cells``, in cell order; the first cell's label names the run."""
    jobs: dict[str, CellJob] = {}
    for cell in cells:
        key = run_key(cell, sweep)
        job = jobs.get(key)
        if job is None:
            jobs[key] = CellJob(str(registry), key, cell.label, to_yaml(cell.spec), [cell.label], list(cell.evals), threads)
            continue
        job.cells.append(cell.label)
        known = {e.key() for e in job.evals}
        job.evals.extend(e for e in cell.evals if e.key() not in known)
    return list(jobs.values())


@contextmanager
def worker_lock(run_dir: Path) -> Iterator[bool]:
    """Hold the run's worker lock for the block; yields False (and holds nothing) when another process has it."""
    import fcntl

    with open(run_dir / WORKER_LOCK, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        except OSError as exc:  # e.g. ENOLCK on a network filesystem without lock support
            logger.warning("cannot lock %s (%s); working on the run without its worker lock", run_dir, exc)
            yield True
            return
        try:
            yield True
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def lock_held(run_dir: Path) -> bool:
    """True while some worker holds the run's lock (checked without creating anything)."""
    import fcntl

    path = run_dir / WORKER_LOCK
    try:
        handle = open(path)
    except OSError:
        return False
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:  # no locks on this filesystem: the manifest's status is all there is
            return False
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def worker_info() -> dict[str, Any]:
    """Where this worker runs: host, pid and, under SLURM, the job (``<array>_<task>`` for an array task)."""
    info: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid()}
    array, task = os.environ.get("SLURM_ARRAY_JOB_ID"), os.environ.get("SLURM_ARRAY_TASK_ID")
    if array and task:
        info["slurm_job"] = f"{array}_{task}"
    elif os.environ.get("SLURM_JOB_ID"):
        info["slurm_job"] = os.environ["SLURM_JOB_ID"]
    if os.environ.get("SLURM_RESTART_COUNT"):
        info["slurm_restarts"] = int(os.environ["SLURM_RESTART_COUNT"])
    return info


def run_job(job: CellJob, should_stop: Callable[[], bool] = lambda: False) -> JobOutcome:
    """Train (or resume) the job's run, then fly its evaluations not yet stored; see the module docstring."""
    import torch

    from ldectl.errors import LdectlError
    from ldectl.specs.resolve import spec_from_text
    from ldectl.store.registry import Registry
    from ldectl.training.run import new_training_run, train

    torch.set_num_threads(job.threads)
    registry = Registry(job.registry).open(create=True)
    run = registry.find_by_key(job.run_key)
    created = run is None
    if run is None:
        run = new_training_run(registry, spec_from_text(job.spec_text, job.label), run_key=job.run_key)
    outcome = JobOutcome(job.label, "finished", run.id)
    with worker_lock(run.dir) as held:
        if not held:
            outcome.outcome = "busy"
            return outcome
        try:
            manifest = run.update_manifest(worker=worker_info(), last_error=None)
            if manifest.get("status") != "finished":
                outcome.trained = "started" if created else "resumed"
                result = train(None, registry=registry, resume=run.id, should_stop=should_stop)
                if result.status != "finished":
                    outcome.outcome = "interrupted"
                    return outcome
            for planned in job.evals:
                if should_stop():
                    outcome.outcome = "interrupted"
                    return outcome
                if stored_eval(run, planned) is None:
                    fly(run, planned, registry.root)
                    outcome.evaluated.append(planned.key())
        except KeyboardInterrupt:
            outcome.outcome = "interrupted"
            return outcome
        except Exception as exc:
            outcome.outcome = "failed"
            outcome.error = exc.line() if isinstance(exc, LdectlError) else f"{type(exc).__name__}: {exc}"
            logger.exception("sweep cell %s failed", job.label)
            try:
                run.update_manifest(last_error=outcome.error.splitlines()[0][:500] if outcome.error else None)
            except Exception:  # the original error matters more
                logger.exception("cannot record the error of run %s", run.id)
    return outcome


def stored_eval(run: Any, planned: PlannedEval) -> dict[str, Any] | None:
    """The newest evaluation stored under ``run`` of exactly ``planned``'s episodes and checkpoint, if any."""
    from ldectl.errors import CheckpointError
    from ldectl.evaluation.compare.backend import find_stored_eval
    from ldectl.evaluation.compare.episode_sets import EpisodeSet

    episode_set = EpisodeSet(planned.scenario, planned.formation, planned.episodes, planned.seed, planned.random)
    try:
        checkpoint = {"checkpoint": planned.checkpoint,
                      "checkpoint_file": f"checkpoints/{run.resolve_checkpoint(planned.checkpoint).name}"}
    except CheckpointError:
        return None
    found = find_stored_eval(run, episode_set, checkpoint)
    return dict(found) if found is not None else None


def fly(run: Any, planned: PlannedEval, registry: Path) -> None:
    """Evaluate ``run`` on ``planned`` and store the per-episode records under the run."""
    from ldectl.evaluation.policies import evaluate_named

    where: dict[str, Any] = {"random": planned.episodes} if planned.random else {
        "scenario": planned.scenario_ref, "episodes": planned.episodes}
    evaluate_named(run.id, **where, formation=planned.formation_ref, seed=planned.seed, registry=registry,
                   checkpoint=planned.checkpoint, device=_device(run), record=True)


def _device(run: Any) -> str:
    import yaml

    spec = yaml.safe_load(run.spec_text()) or {}
    return str(spec.get("device") or "auto")
