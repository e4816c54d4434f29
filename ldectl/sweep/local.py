"""The local executor: each job in its own process, up to N at a time, each with its share of the cores.

Every job runs in a fresh (spawned) process with ``OMP_NUM_THREADS`` and
torch's thread count set to the job's threads, so N jobs of T threads keep
N·T cores busy. A process is independent of the others: one killed or
crashed worker costs only its own job, which the registry then shows as
interrupted or failed. SIGINT/SIGTERM to the parent is passed on to the
running workers, which checkpoint and stop; no new job starts after it.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from ldectl.sweep.jobs import CellJob, JobOutcome

POLL_S = 0.5


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def default_parallel(threads: int) -> int:
    """The default ``--jobs``: the cores divided by the threads of one run (at least 1)."""
    return max(1, available_cores() // max(1, threads))


def run_local(
    jobs: Sequence[CellJob],
    parallel: int,
    *,
    stop_requested: Callable[[], bool] = lambda: False,
    on_start: Callable[[CellJob], None] | None = None,
) -> list[JobOutcome]:
    """Run ``jobs`` in up to ``parallel`` worker processes; outcomes in job order."""
    context = multiprocessing.get_context("spawn")
    waiting = list(jobs)
    active: dict[int, tuple[Any, CellJob, Connection]] = {}
    outcomes: dict[str, JobOutcome] = {}
    forwarded = False
    while waiting or active:
        if stop_requested() and not forwarded:
            forwarded = True
            waiting.clear()
            for process, _, _ in active.values():
                if process.is_alive():
                    os.kill(process.pid, signal.SIGTERM)
        while waiting and len(active) < parallel and not forwarded:
            job = waiting.pop(0)
            receiver, sender = context.Pipe(duplex=False)
            process = context.Process(target=_worker, args=(job, sender), name=f"ldectl-sweep-{job.label}", daemon=False)
            process.start()
            sender.close()
            active[process.sentinel] = (process, job, receiver)
            if on_start is not None:
                on_start(job)
        if not active:
            break
        for sentinel in wait(list(active), timeout=POLL_S):
            process, job, receiver = active.pop(sentinel)  # type: ignore[call-overload]
            process.join()
            outcomes[job.label] = _outcome(job, process.exitcode, receiver)
            receiver.close()
    for job in jobs:
        outcomes.setdefault(job.label, JobOutcome(job.label, "interrupted", error="not started: the sweep was stopped"))
    return [outcomes[job.label] for job in jobs]


def _outcome(job: CellJob, exitcode: int | None, receiver: Connection) -> JobOutcome:
    if receiver.poll():
        try:
            data = receiver.recv()
            return JobOutcome(**data)
        except (EOFError, OSError, TypeError):
            pass
    how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit code {exitcode}"
    return JobOutcome(job.label, "interrupted", error=f"worker process ended with {how} before reporting")


def _worker(job: CellJob, sender: Connection) -> None:
    """A worker process: its thread share first (before torch loads), signals as stop requests, then the job."""
    threads = str(job.threads)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = threads
    received: list[int] = []

    def stop(signum: int, frame: Any) -> None:
        if received:
            raise KeyboardInterrupt
        received.append(signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which passes it on once
    from ldectl.sweep.jobs import run_job

    outcome = run_job(job, should_stop=lambda: bool(received))
    sender.send(outcome.to_json())
    sender.close()
