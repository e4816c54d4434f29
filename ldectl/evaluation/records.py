"""Evaluations stored under a run: per-episode records in ``evals/<eval_id>.h5``, listed in the manifest."""

from __future__ import annotations

import math
from typing import Any

from ldectl.evaluation.runner import EvalResult, write_eval_records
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
    it flew under, if any); returns the eval id."""
    eval_id, path = run.new_eval_path()
    write_eval_records(path, result)
    run.record_eval(eval_id, path, {
        "scenario": result.scenario, "formation": result.formation, "episodes": result.episodes, "seed": result.seed,
        "random": random, "checkpoint": checkpoint, "summary": metric_means(result.metrics),
        **({"shield": shield} if shield else {}),
    })
    return eval_id
