"""The state of each cell of a sweep, read from the registry (and, for SLURM, the queue).

States:

- ``pending``: no run yet;
- ``queued``: a SLURM job for it waits in the queue (``squeue``; no accounting needed);
- ``running``: a worker holds the run's lock;
- ``finished``: trained to its budget and every planned evaluation stored;
- ``interrupted``: stopped before that (a signal, a time limit, a killed
  worker, or evaluations still missing): ``sweep run`` continues it exactly;
- ``failed``: the worker raised; ``error`` is the last error line.

The registry's manifests are the source of truth; the worker lock tells a
live run from one whose worker died.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ldectl.specs.cells import Cell
from ldectl.store.registry import Registry, Run
from ldectl.sweep.jobs import lock_held, run_key, stored_eval

CELL_STATES: tuple[str, ...] = ("pending", "queued", "running", "interrupted", "failed", "finished")


@dataclass
class CellStatus:
    """One cell's state and the facts behind it."""

    label: str
    grid: str
    state: str
    run_id: str | None = None
    run_status: str | None = None
    frames: int = 0
    budget: dict[str, Any] = field(default_factory=dict)
    evals_done: int = 0
    evals_planned: int = 0
    error: str | None = None
    slurm_job: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "grid": self.grid, "state": self.state, "run_id": self.run_id,
                "run_status": self.run_status, "frames": self.frames, "budget": self.budget, "evals_done": self.evals_done,
                "evals_planned": self.evals_planned, "error": self.error, "slurm_job": self.slurm_job}


def runs_by_key(registry: Registry) -> dict[str, Run]:
    """Every run of the registry that has a run key, by key (the oldest when a key repeats)."""
    if not (registry.root / "FORMAT").is_file():
        return {}
    registry.open(create=False)
    out: dict[str, Run] = {}
    for manifest in registry.list_runs():
        key = manifest.get("run_key")
        if key and key not in out:
            out[key] = Run(registry, manifest["run_id"], manifest)
    return out


def cell_states(
    cells: Sequence[Cell], sweep: str, registry: Registry, queued: Mapping[str, str] | None = None
) -> list[CellStatus]:
    """The state of every cell; ``queued`` maps run keys to the SLURM job waiting for them."""
    runs = runs_by_key(registry)
    queued = queued or {}
    return [cell_state(cell, runs.get(run_key(cell, sweep)), queued.get(run_key(cell, sweep))) for cell in cells]


def cell_state(cell: Cell, run: Run | None, queued_job: str | None = None) -> CellStatus:
    status = CellStatus(cell.label, cell.grid, "pending", evals_planned=len(cell.evals),
                        budget=cell.spec.budget.model_dump(exclude_none=True), slurm_job=queued_job)
    if run is None:
        status.state = "queued" if queued_job else "pending"
        return status
    manifest = run.manifest
    status.run_id, status.run_status = run.id, manifest.get("status")
    status.frames = int(manifest.get("frames") or manifest.get("step") or 0)
    status.error = manifest.get("last_error")
    status.slurm_job = queued_job or (manifest.get("worker") or {}).get("slurm_job")
    if lock_held(run.dir):
        status.state = "running"
        return status
    if status.run_status == "finished":
        status.evals_done = sum(stored_eval(run, planned) is not None for planned in cell.evals)
        if status.evals_done == status.evals_planned and not status.error:
            status.state = "finished"
            return status
    if queued_job:
        status.state = "queued"
    elif status.error or status.run_status == "failed":
        status.state = "failed"
        status.error = status.error or "training failed (no error line recorded)"
    else:
        status.state = "interrupted"
    return status


def counts(statuses: Sequence[CellStatus]) -> dict[str, int]:
    """How many cells are in each state (every state listed, zeros included)."""
    out = dict.fromkeys(CELL_STATES, 0)
    for status in statuses:
        out[status.state] += 1
    return out
