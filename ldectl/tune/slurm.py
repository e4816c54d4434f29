"""Tuning workers as a SLURM job array (``ldectl tune SPACE --executor slurm --jobs N``).

Each array task is one worker (:func:`ldectl.tune.workers.worker_loop`) with
the space's ``resources`` (the sweep's :class:`~ldectl.specs.sweep.ResourcesSpec`):
the tasks share the study through its journal in the registry, so the
registry must be on a filesystem every node sees. A task stopped early
(SIGTERM on preemption or ``scancel --signal=TERM``, SIGUSR2 before its time
limit) checkpoints the trial in hand and requeues itself through submitit;
the requeued task claims that stale trial and resumes its run exactly.
Submission, the job name and queue states reuse :mod:`ldectl.sweep.slurm`.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from ldectl.specs.sweep import ResourcesSpec
from ldectl.store.registry import Registry
from ldectl.sweep import slurm
from ldectl.tune.workers import TuneRequest, worker_loop

try:  # the job class must be importable (by reference) where the job unpickles it
    from submitit.helpers import Checkpointable as _Checkpointable
    from submitit.helpers import DelayedSubmission as _DelayedSubmission
except ImportError:  # without the cluster extra: only the local executor
    _Checkpointable = object  # type: ignore[assignment,misc]
    _DelayedSubmission = None


def array_name(study: str) -> str:
    """The name the study's array is submitted under (``squeue --name ldectl-<this>`` finds its jobs)."""
    return f"tune-{study}"


def logs_folder(registry: Registry, study: str, logs: Path | None = None) -> Path:
    """submitit's job files and logs: ``--logs``, else ``slurm-logs/tune-<study>`` beside the registry (as a sweep's)."""
    return logs if logs is not None else registry.root.resolve().parent / "slurm-logs" / array_name(study)


class SlurmTuneWorker(_Checkpointable):  # type: ignore[misc,valid-type]
    """One tuning worker as submitit runs it: stops cleanly on SIGTERM/SIGUSR2, then checkpoints and requeues."""

    def __init__(self, request: TuneRequest, threads: int) -> None:
        self.request, self.threads = request, threads

    def __call__(self) -> dict[str, Any]:
        import torch

        torch.set_num_threads(self.threads)
        received, requeue = slurm.catch_stop_signals()
        ran = worker_loop(self.request, lambda: bool(received), int(os.environ.get("SLURM_ARRAY_TASK_ID", "0")))
        if received and callable(requeue):
            sys.stderr.write(f"ldectl: tuning worker stopped on signal {received[0]} after {ran} trials; requeueing\n")
            requeue(signal.SIGUSR2, None)  # saves checkpoint()'s submission, requeues, exits
        return {"trials": ran}

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """The same worker again: trials and runs live in the registry, so the requeued worker takes over."""
        return _DelayedSubmission(SlurmTuneWorker(self.request, self.threads))


def absolute(request: TuneRequest) -> TuneRequest:
    """``request`` with its space and registry as absolute paths, as a job started elsewhere needs them."""
    registry = Registry(request.registry).root.resolve()
    return replace(request, space_path=str(Path(request.space_path).resolve()), registry=str(registry))


def job_script(folder: Path, resources: ResourcesSpec, study: str, jobs: int) -> str:
    """The ``sbatch`` script of the array (what ``--dry-run`` prints; needs no SLURM)."""
    return slurm.job_script(folder, resources, array_name(study), jobs)


def submit_workers(request: TuneRequest, jobs: int, resources: ResourcesSpec, folder: Path, study: str) -> list[str]:
    """Submit ``jobs`` workers of the study as one array; returns their SLURM job ids (``<array>_<task>``)."""
    slurm.require_slurm()
    folder.mkdir(parents=True, exist_ok=True)
    ex = slurm.executor(folder, resources, array_name(study))
    request = absolute(request)
    with ex.batch():
        handles = [ex.submit(SlurmTuneWorker(request, resources.cpus)) for _ in range(jobs)]
    return [str(h.job_id) for h in handles]
