"""`ldectl tune export`: a study's best trial as a named preset that `ldectl train --preset NAME` uses."""

from __future__ import annotations

from pathlib import Path

import optuna

from ldectl.errors import UsageError
from ldectl.specs.loading import dump_yaml, library_dir
from ldectl.specs.presets import PRESETS, PresetFile
from ldectl.store.durable import atomic_write_text
from ldectl.tune.study import decode_params, study_status


def export_preset(study: optuna.Study, name: str, out: Path | None = None) -> tuple[Path, PresetFile]:
    """Write the best trial's values as preset ``name`` (default: the shipped presets folder); returns the path.

    The file records the study's name, budget, objective and best value beside the values.

    Raises:
        UsageError: no finished trial yet, or a name that is a built-in preset.
    """
    if name in PRESETS:
        raise UsageError(f"preset name '{name}'", "--preset", f"'{name}' is built in; choose another name")
    status = study_status(study)
    if status.best is None:
        raise UsageError(f"study '{study.study_name}' has no finished trial", "tune export", "let a trial finish first")
    best = study.best_trial
    attrs = study.user_attrs
    preset = PresetFile(
        name=name,
        description=f"Best trial ({best.number}) of study {study.study_name}, value {best.value:.4f}.",
        algorithm=attrs["algorithm"],
        values=decode_params(best.params),
        study={"name": study.study_name, "best_trial": best.number, "best_value": best.value,
               "trials": status.states, "budget": attrs.get("budget"), "objective": attrs.get("objective")},
    )
    path = out if out is not None else library_dir("presets") / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, dump_yaml(preset.model_dump(mode="json")))
    return path, preset
