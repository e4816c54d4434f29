"""``ldectl sweep run`` and ``ldectl sweep status``: plan from the registry, hand jobs to an executor.

A sweep is idempotent: each call reads every cell's state and runs only what
is left. A cell that is finished, running or queued is skipped; a pending
cell is started; an interrupted or failed one is resumed exactly where its
last checkpoint left it (and its missing evaluations flown). Running the
same sweep again after any failure, or after more cells were added to the
file, is always safe.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ldectl.errors import UsageError
from ldectl.specs.cells import Sweep, load_sweep
from ldectl.store.registry import Registry
from ldectl.sweep import slurm
from ldectl.sweep.jobs import CellJob, JobOutcome, jobs_for
from ldectl.sweep.local import default_parallel, run_local
from ldectl.sweep.state import CellStatus, cell_states, counts

Executor = Literal["local", "slurm"]
EXECUTORS: tuple[str, ...] = ("local", "slurm")
_SKIP = ("finished", "running", "queued")


@dataclass
class SweepPlan:
    """Each cell's state now, and the jobs a run would hand out (with what each does: start or resume)."""

    sweep: Sweep
    registry: Registry
    statuses: list[CellStatus]
    jobs: list[CellJob]
    actions: dict[str, str] = field(default_factory=dict)  # job label -> "start" | "resume"


def logs_folder(registry: Registry, sweep: str, logs: Path | None = None) -> Path:
    """Where submitit keeps a sweep's job files and logs: ``--logs``, else ``slurm-logs/<sweep>`` beside the registry."""
    return logs if logs is not None else registry.root.resolve().parent / "slurm-logs" / sweep


def plan_sweep(path: Path, registry: Registry, *, logs: Path | None = None, queue: bool = True) -> SweepPlan:
    """Load the sweep and decide which jobs a run would start or resume."""
    sweep = load_sweep(path)
    check_references(sweep)
    queued = slurm.queued_runs(logs_folder(registry, sweep.name, logs), sweep.name) if queue else {}
    statuses = cell_states(sweep.cells, sweep.name, registry, queued)
    by_label = {s.label: s for s in statuses}
    threads = sweep.spec.resources.cpus
    jobs, actions = [], {}
    for job in jobs_for(sweep.cells, sweep.name, registry.root, threads):
        states = [by_label[label].state for label in job.cells]
        if all(state == "finished" for state in states) or any(state in ("running", "queued") for state in states):
            continue
        jobs.append(job)
        actions[job.label] = "start" if all(state == "pending" for state in states) else "resume"
    return SweepPlan(sweep, registry, statuses, jobs, actions)


def check_references(sweep: Sweep) -> None:
    """The sweep's reference controllers must exist (the spec layer cannot know the controllers)."""
    from ldectl.algos.controllers import CONTROLLERS

    for i, name in enumerate(sweep.spec.references):
        if name not in CONTROLLERS:
            raise UsageError(f"unknown controller {name!r}", f"{sweep.path}: references.{i}",
                             f"use one of {', '.join(sorted(CONTROLLERS))}")


def run_sweep(
    path: Path,
    *,
    executor: str = "local",
    parallel: int | None = None,
    dry_run: bool = False,
    registry: Path | None = None,
    logs: Path | None = None,
    wait: bool = False,
    stop_requested: Callable[[], bool] = lambda: False,
    on_event: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run what is left of the sweep at ``path``; returns the ``sweep run --json`` object (without schema_version).

    Raises:
        UsageError: an unknown executor, ``--jobs`` below 1, no SLURM for ``slurm``, submitit missing.
        SpecError: an invalid sweep file.
    """
    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}", "--executor", f"use one of: {', '.join(EXECUTORS)}")
    if parallel is not None and parallel < 1:
        raise UsageError(f"--jobs {parallel}", "sweep run", "run at least one job at a time")
    started = time.monotonic()
    reg = Registry(registry)
    plan = plan_sweep(path, reg, logs=logs, queue=executor == "slurm")
    spec = plan.sweep.spec
    payload: dict[str, Any] = {
        "sweep": spec.name, "path": str(path), "executor": executor, "registry": str(reg.root), "dry_run": dry_run,
        "cells": [{**s.to_json(), "action": _action(plan, s)} for s in plan.statuses],
        "jobs": [{**job.describe(), "action": plan.actions[job.label]} for job in plan.jobs],
        "counts": counts(plan.statuses),
    }
    folder = logs_folder(reg, spec.name, logs)
    if executor == "slurm":
        payload["logs"] = str(folder)
    if dry_run:
        if executor == "slurm":
            payload["script"] = slurm.job_script(folder, spec.resources, spec.name, len(plan.jobs))
        else:
            payload["parallel"] = parallel or default_parallel(spec.resources.cpus)
        return payload
    if executor == "local":
        payload["parallel"] = parallel or default_parallel(spec.resources.cpus)
        outcomes = run_local(plan.jobs, payload["parallel"], stop_requested=stop_requested,
                             on_start=(lambda job: on_event(f"{plan.actions[job.label]} {job.label}")) if on_event else None)
        payload["outcomes"] = [o.to_json() for o in outcomes]
        payload.update(_summary(plan, outcomes))
    else:
        ids = slurm.submit(plan.jobs, folder, spec.resources, spec.name) if plan.jobs else {}
        payload["slurm_jobs"] = {job.label: ids[job.run_key] for job in plan.jobs}
        payload.update({"started": [j.label for j in plan.jobs if plan.actions[j.label] == "start"],
                        "resumed": [j.label for j in plan.jobs if plan.actions[j.label] == "resume"]})
        if wait and ids:
            wait_for_queue(spec.name, set(ids.values()), stop_requested=stop_requested, on_event=on_event)
            after = cell_states(plan.sweep.cells, spec.name, reg)
            payload["final"] = [s.to_json() for s in after]
            payload["counts"] = counts(after)
    payload["wall_s"] = round(time.monotonic() - started, 3)
    return payload


def _action(plan: SweepPlan, status: CellStatus) -> str:
    for job in plan.jobs:
        if status.label in job.cells:
            return plan.actions[job.label]
    return "skip"


def _summary(plan: SweepPlan, outcomes: list[JobOutcome]) -> dict[str, Any]:
    after = cell_states(plan.sweep.cells, plan.sweep.name, plan.registry)
    return {
        "started": [o.label for o in outcomes if o.trained == "started"],
        "resumed": [o.label for o in outcomes if o.trained == "resumed"],
        "evaluated": [o.label for o in outcomes if o.evaluated],
        "final": [s.to_json() for s in after],
        "counts": counts(after),
    }


def wait_for_queue(
    sweep: str, job_ids: set[str], *, poll_s: float = 3.0, stop_requested: Callable[[], bool] = lambda: False,
    on_event: Callable[[str], None] | None = None,
) -> None:
    """Block until none of ``job_ids`` is in the SLURM queue any more (requeued jobs count as still there)."""
    last = None
    while not stop_requested():
        live = {job: state for job, state in slurm.queue(sweep).items() if job in job_ids}
        if not live:
            return
        summary = ", ".join(f"{n} {state.lower()}" for state, n in sorted(_tally(live.values()).items()))
        if on_event is not None and summary != last:
            on_event(f"waiting: {summary}")
            last = summary
        time.sleep(poll_s)


def _tally(states: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for state in states:
        out[state] = out.get(state, 0) + 1
    return out


def sweep_status(path: Path, *, registry: Path | None = None, logs: Path | None = None) -> dict[str, Any]:
    """The ``sweep status --json`` object: every cell's state, and how many cells are in each."""
    reg = Registry(registry)
    plan = plan_sweep(path, reg, logs=logs)
    return {"sweep": plan.sweep.name, "path": str(path), "registry": str(reg.root),
            "cells": [s.to_json() for s in plan.statuses], "counts": counts(plan.statuses)}
