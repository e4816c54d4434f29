"""The SLURM executor: one job array through submitit, requeued with a checkpoint when stopped early.

Each job runs one :class:`~ldectl.sweep.jobs.CellJob` inside a
:class:`SlurmCellJob`, a ``submitit.helpers.Checkpointable``. SLURM sends
SIGUSR2 ``signal_delay_s`` before the time limit (and preemption, or
``scancel --signal=TERM``, sends SIGTERM); the job turns either into a stop
request, so the trainer finishes its iteration, writes a checkpoint and
marks the run interrupted. Then submitit's own handler takes over: it calls
:meth:`SlurmCellJob.checkpoint`, which returns the same job, saves it and
requeues the array task, and the requeued task resumes the run exactly
from the registry.

Job states come from ``squeue`` and the registry's manifests, never from
``sacct``, so a cluster without accounting storage works. The submitting
side records which array task runs which cell in ``<logs>/jobs.json``
(outside the registry; the logs folder is submitit's).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ldectl.errors import UsageError
from ldectl.specs.sweep import ResourcesSpec
from ldectl.sweep.jobs import CellJob, run_job

JOBS_FILE = "jobs.json"
MAX_TIMEOUT_REQUEUES = 3
"""How often submitit requeues a job that reached its time limit before giving up (submitit's default)."""
SUBMITIT_FIX = "pip install 'ldectl[cluster]'"


LIVE_STATES = frozenset({"PENDING", "CONFIGURING", "RUNNING", "COMPLETING", "SUSPENDED", "REQUEUED", "REQUEUE_HOLD",
                         "REQUEUE_FED", "RESIZING", "SIGNALING", "STAGE_OUT"})
"""Job states in which a job still holds its cell: ``squeue`` also lists jobs that just ended, for a while."""


def job_name(sweep: str) -> str:
    """The SLURM job name of a sweep's array (what ``squeue --name`` finds)."""
    return f"ldectl-{sweep}"


def _submitit() -> Any:
    try:
        import submitit
    except ImportError as exc:
        raise UsageError("the slurm executor needs submitit", str(exc), SUBMITIT_FIX) from None
    return submitit


try:  # the job class must be importable (by reference) where the job unpickles it
    from submitit.helpers import Checkpointable as _Checkpointable
    from submitit.helpers import DelayedSubmission as _DelayedSubmission
except ImportError:  # without the cluster extra: only the local executor
    _Checkpointable = object  # type: ignore[assignment,misc]
    _DelayedSubmission = None


def catch_stop_signals() -> tuple[list[int], Any]:
    """Record SIGTERM and SIGUSR2 in the returned list instead of dying (the job checks it and stops cleanly), and
    return the handler submitit had installed for SIGUSR2, its checkpoint-and-requeue."""
    received: list[int] = []
    requeue = signal.getsignal(signal.SIGUSR2)

    def stop(signum: int, frame: Any) -> None:
        received.append(signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGUSR2, stop)
    return received, requeue


class SlurmCellJob(_Checkpointable):  # type: ignore[misc,valid-type]
    """A sweep job as submitit runs it: stops cleanly on SIGTERM/SIGUSR2, then checkpoints and requeues."""

    def __init__(self, job: CellJob) -> None:
        self.job = job

    def __call__(self) -> dict[str, Any]:
        received, requeue = catch_stop_signals()
        outcome = run_job(self.job, should_stop=lambda: bool(received))
        if outcome.outcome == "interrupted" and received and callable(requeue):
            sys.stderr.write(f"ldectl: {self.job.label} checkpointed on signal {received[0]}; requeueing\n")
            requeue(signal.SIGUSR2, None)  # saves checkpoint()'s submission, requeues, exits
        return outcome.to_json()

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """The same job again: the run's progress lives in the registry, so the requeued job resumes it."""
        return _DelayedSubmission(SlurmCellJob(self.job))


def parameters(resources: ResourcesSpec, sweep: str) -> dict[str, Any]:
    """submitit's SLURM parameters for the sweep's resources."""
    params: dict[str, Any] = {
        "job_name": job_name(sweep), "time": resources.time_min, "cpus_per_task": resources.cpus,
        "mem": f"{int(round(resources.mem_gb * 1024))}MB", "signal_delay_s": resources.signal_delay_s,
        "additional_parameters": resources.sbatch_parameters(),
    }
    if resources.gpus:
        params["gpus_per_node"] = resources.gpus
    if resources.partition:
        params["partition"] = resources.partition
    if resources.account:
        params["account"] = resources.account
    if resources.max_parallel:
        params["array_parallelism"] = resources.max_parallel
    return params


def executor(folder: Path, resources: ResourcesSpec, sweep: str) -> Any:
    """A submitit SLURM executor with the sweep's resources."""
    ex = _submitit().SlurmExecutor(folder=str(folder), max_num_timeout=MAX_TIMEOUT_REQUEUES)
    ex.update_parameters(**parameters(resources, sweep))
    return ex


def job_script(folder: Path, resources: ResourcesSpec, sweep: str, count: int) -> str:
    """The ``sbatch`` script the array of ``count`` jobs is submitted with (what ``--dry-run`` prints; needs no SLURM)."""
    _submitit()
    from submitit.slurm.slurm import _make_sbatch_string

    command = " ".join([sys.executable, "-u -m submitit.core._submit", shlex.quote(str(folder))])
    return str(_make_sbatch_string(command=command, folder=str(folder), map_count=max(count, 1), **parameters(resources, sweep)))


def submit(jobs: Sequence[CellJob], folder: Path, resources: ResourcesSpec, sweep: str) -> dict[str, str]:
    """Submit ``jobs`` as one array; returns run key -> SLURM job id (``<array>_<task>``), also saved to jobs.json."""
    require_slurm()
    folder.mkdir(parents=True, exist_ok=True)
    ex = executor(folder, resources, sweep)
    with ex.batch():
        handles = [ex.submit(SlurmCellJob(job)) for job in jobs]
    ids = {job.run_key: str(handle.job_id) for job, handle in zip(jobs, handles, strict=True)}
    record = {**submitted(folder), **ids}
    tmp = folder / f".{JOBS_FILE}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, folder / JOBS_FILE)
    return ids


def submitted(folder: Path) -> dict[str, str]:
    """Run key -> the SLURM job last submitted for it (from ``<folder>/jobs.json``; empty if none)."""
    try:
        data = json.loads((folder / JOBS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def slurm_available() -> bool:
    """True when ``sbatch`` is on the PATH and ``scontrol ping`` reaches a controller."""
    if shutil.which("sbatch") is None or shutil.which("scontrol") is None:
        return False
    try:
        ping = subprocess.run(["scontrol", "ping"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return ping.returncode == 0 and "UP" in ping.stdout


def require_slurm() -> None:
    if not slurm_available():
        raise UsageError("no SLURM cluster reachable (sbatch missing or `scontrol ping` fails)", "--executor slurm",
                         "run on a cluster's login node, or start one here with `scripts/slurm-local.sh up`")


def queue(sweep: str) -> dict[str, str]:
    """SLURM job id -> state (PENDING, RUNNING, ...) of the sweep's jobs still in the queue, one line per array task."""
    if shutil.which("squeue") is None:
        return {}
    try:
        out = subprocess.run(["squeue", "-h", "-r", "-o", "%i|%T", "--name", job_name(sweep)], capture_output=True,
                             text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return {}
    if out.returncode != 0:
        return {}
    states = {}
    for line in out.stdout.splitlines():
        job_id, _, state = line.strip().partition("|")
        if job_id and state in LIVE_STATES:
            states[job_id] = state
    return states


def queued_runs(folder: Path, sweep: str) -> dict[str, str]:
    """Run key -> SLURM job id, for the submitted jobs that are still in the queue (pending or running)."""
    live = queue(sweep)
    return {key: job for key, job in submitted(folder).items() if job in live}
