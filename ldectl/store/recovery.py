"""Getting runs back after a crash: the run folders a listing cannot read, and resuming from an older checkpoint.

Kept apart from :mod:`ldectl.store.registry` (the layout and the everyday
bookkeeping) because only recovery needs them: ``runs list`` reports the
damaged folders beside the readable runs, and ``train --resume RUN
--checkpoint step_N`` rewinds a run whose ``last`` checkpoint is damaged.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from ldectl.errors import CheckpointError
from ldectl.names import RUN_ID_RE
from ldectl.store.registry import Registry, Run

_STEP_FILE_RE = re.compile(r"^step_(\d+)\.h5\Z")


def damaged_runs(registry: Registry, listed: list[dict[str, Any]] | None = None) -> list[dict[str, str]]:
    """The run folders :meth:`Registry.list_runs` leaves out (no manifest, or one that cannot be read), with the reason.

    Each is ``{"run_id", "path", "error"}``; ``ldectl runs rm RUN_ID`` removes any of them.
    ``listed`` is the listing already made (saves making it again).
    """
    registry.open(create=False)
    if not registry.runs_dir.is_dir():
        return []
    known = {m["run_id"] for m in (registry.list_runs() if listed is None else listed)}
    damaged = []
    for entry in sorted(os.scandir(registry.runs_dir), key=lambda e: e.name):
        if RUN_ID_RE.match(entry.name) and entry.name not in known and entry.is_dir():
            try:
                loaded = Run.load(registry, entry.name)
                error = f"its manifest names run {loaded.manifest.get('run_id')}" if loaded.manifest.get(
                    "run_id") != entry.name else "it appeared while the registry was listed"
            except CheckpointError as exc:
                error = exc.line()
            damaged.append({"run_id": entry.name, "path": entry.path, "error": error})
    return damaged


def rewind_to(run: Run, step: int, *, best_step: int | None, best_score: float | None) -> None:
    """Make the checkpoint of ``step`` the run's ``last`` (resuming from an older checkpoint).

    ``best_step`` and ``best_score`` are that checkpoint's own record of its
    best evaluation: a ``best`` pointer past ``step`` belongs to the
    continuation being abandoned and moves back to the best checkpoint file
    that still exists at or before ``step`` (else to ``step``'s own). Step
    files past ``step`` are then deleted (:meth:`Run.discard_unrecorded_checkpoints`),
    so the resumed run can write those steps again.
    """
    relative = f"checkpoints/step_{step}.h5"
    if not (run.dir / relative).is_file():
        raise CheckpointError(f"run {run.id} has no checkpoint step_{step}", str(run.dir / relative),
                              "list the run's checkpoints with `ldectl runs show RUN_ID`")
    best_file = relative
    if best_step is not None and best_step <= step and (run.dir / f"checkpoints/step_{best_step}.h5").is_file():
        best_file = f"checkpoints/step_{best_step}.h5"

    # only the writer (who holds the run's writer lock) changes the pointers, so reading them first is safe
    pointers = dict(run.refresh().get("checkpoints") or {})
    changes: dict[str, Any] = {"step": step}
    match = _STEP_FILE_RE.match(Path(pointers.get("best") or "").name)
    if match is None or int(match.group(1)) > step:
        pointers["best"] = best_file
        changes["best_score"] = best_score
    pointers["last"] = relative
    run.update_manifest(checkpoints=pointers, **changes)
    run.discard_unrecorded_checkpoints()
