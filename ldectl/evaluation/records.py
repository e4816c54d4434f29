"""Evaluations stored under a run: per-episode records in ``evals/<eval_id>.h5``, listed in the manifest."""

from __future__ import annotations

import math
import os
import tempfile
from typing import Any

from ldectl.evaluation.runner import EvalResult, write_eval_records
from ldectl.store.disk import writing
from ldectl.store.faults import fault_point
from ldectl.store.registry import Run


def metric_means(metrics: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """``{key: mean}`` of an evaluation's summaries (None where undefined)."""
    out: dict[str, float | None] = {}
    for key, summary in metrics.items():
        mean = summary.get("mean")
        out[key] = float(mean) if mean is not None and math.isfinite(mean) else None
    return out


def record_run_eval(run: Run, result: EvalResult, *, random: bool, checkpoint: str, shield: str | None = None) -> str:
    """Store an evaluation's per-episode records under ``run`` and list them in its manifest (with the shield
    it flew under, if any); returns the eval id.

    The records file appears whole or not at all (see :func:`write_eval_records`); if listing it in the
    manifest fails (a full or read-only disk), the file is removed again, so no unlisted file is left.
    """
    eval_id, path = run.new_eval_path()
    write_eval_records(path, result)
    try:
        fault_point("eval.written", path)
        run.record_eval(eval_id, path, {
            "scenario": result.scenario, "formation": result.formation, "episodes": result.episodes, "seed": result.seed,
            "random": random, "checkpoint": checkpoint, "summary": metric_means(result.metrics),
            **({"shield": shield} if shield else {}),
        })
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return eval_id


def check_recordable(run: Run) -> None:
    """Fail now, not after the episodes are flown, if the run's ``evals/`` folder cannot take a file
    (a read-only registry, no permission): creates and removes an empty temporary file there."""
    folder = run.dir / "evals"
    with writing(folder, f"record an evaluation of run {run.id}"):
        folder.mkdir(exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(probe)
