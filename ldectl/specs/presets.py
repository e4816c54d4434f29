"""Named hyperparameter sets for `ldectl train --preset NAME`.

Two kinds, one namespace: the built-in functions of :data:`PRESETS`
(``paper``), and preset files — the shipped ``ldectl/library/presets/*.yaml``,
written by ``ldectl tune export`` from a study's best trial — each a
:class:`PresetFile`: a learner and dotted field values, with the study's
budget and objective recorded beside them. A preset returns a new, validated
experiment; it never touches the scenario or formation.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError

from ldectl.errors import SpecError, UsageError
from ldectl.specs.base import VersionedSpec
from ldectl.specs.experiment import ALGORITHM_NAMES, BudgetSpec, ExperimentSpec, LdeMaddpgSpec, MaddpgSpec
from ldectl.specs.loading import library_dir, read_yaml, validation_error

PAPER_TABLE_2 = {"batch_size": 512, "gamma": 0.95, "tau": 0.01, "lr_actor": 1e-4, "lr_critic": 1e-3, "buffer_size": 1_000_000}
"""The paper's table 2 hyperparameters."""

OUR_DEPARTURES_OFF = {
    "global_critic": "concat",
    "own_velocity": True,
    "local_reward": "shared",
    "shaping": {"far_gain": 0.0, "near_gain": 0.0},
    "target_noise": 0.0,
    "critic_lookahead": [],
    "action_penalty": 0.0,
    "max_grad_norm": None,
}
"""Algorithm fields that switch off every departure of ours the paper does not have (where the kind has the field)."""


def paper_preset(spec: ExperimentSpec) -> ExperimentSpec:
    """The method as the paper wrote it: table 2 exactly, and none of our departures.

    Table 2: 200 episodes, batch 512, γ 0.95, τ 0.01, learning rates 1e-4 /
    1e-3, replay 1e6. It gives no parallelism and no update ratio; the preset
    trains one environment with one update per environment step, the MADDPG
    convention (ours), and no uniform-action mixing. Our departures are
    switched off where the learner has them (:data:`OUR_DEPARTURES_OFF`): the
    concat global critic of eq. 11–12, the own velocity in the encoder's input (eq. 6), the shared 1/N local reward, no
    progress shaping, no target smoothing, no critic lookahead, no actor
    penalty, no gradient clipping. Scenario and formation are unchanged.
    Table 2 is the MADDPG family's; for another learner the preset is refused
    (the paper gives no hyperparameters for its baselines).
    """
    if not isinstance(spec.algorithm, LdeMaddpgSpec | MaddpgSpec):  # GAT-MADDPG's spec is an LdeMaddpgSpec
        raise UsageError(
            f"--preset paper with --algo {spec.algorithm.kind}", "the paper's table 2 holds the MADDPG family's values only",
            "drop --preset; this learner's defaults come from its reference implementation",
        )
    fields = type(spec.algorithm).model_fields
    off = {key: value for key, value in OUR_DEPARTURES_OFF.items() if key in fields}
    if "shaping" in off:
        off["shaping"] = spec.algorithm.shaping.model_copy(update=off["shaping"])  # type: ignore[attr-defined]
    if getattr(spec.algorithm, "kind", None) == "gat-maddpg":
        off.pop("local_reward", None)  # fixed to shared already
    algorithm = spec.algorithm.model_copy(update={**PAPER_TABLE_2, **off})
    training = spec.training.model_copy(update={"num_envs": 1, "updates_per_step": 1.0, "random_action_prob": 0.0})
    return revalidate(spec, "--preset paper", algorithm=algorithm, training=training, budget=BudgetSpec(episodes=200))


PRESETS: dict[str, Callable[[ExperimentSpec], ExperimentSpec]] = {"paper": paper_preset}


def revalidate(spec: ExperimentSpec, where: str, **changes: object) -> ExperimentSpec:
    """``spec`` with ``changes``, validated again as a whole (a change can break a cross-field rule)."""
    data = spec.model_dump(mode="python")
    for key, value in changes.items():
        data[key] = value.model_dump(mode="python") if hasattr(value, "model_dump") else value
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where) from None
    except (TypeError, ValueError) as exc:
        raise SpecError(where, "(top level)", str(exc)) from None


class PresetFile(VersionedSpec):
    """A named set of experiment field values for one learner (what ``ldectl tune export`` writes)."""

    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,64}$", description="The --preset name (the file stem).")
    description: str | None = Field(default=None, description="Where the values come from.")
    algorithm: str = Field(description="The learner the values are for; --preset switches the experiment to it.")
    values: dict[str, Any] = Field(description="Dotted experiment field → value.")
    study: dict[str, Any] | None = Field(default=None, description="The study that chose them: budget, objective, best value.")


def preset_names() -> list[str]:
    """Every --preset name: the built-in ones, then the shipped preset files."""
    return [*PRESETS, *sorted(p.stem for p in library_dir("presets").glob("*.yaml") if p.stem not in PRESETS)]


def load_preset_file(path: Path) -> PresetFile:
    """A preset file, validated; its learner must be one the registry knows."""
    data = read_yaml(path)
    try:
        preset = PresetFile.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, str(path), data) from None
    if preset.algorithm not in ALGORITHM_NAMES:
        raise SpecError(str(path), "algorithm", f"unknown learner {preset.algorithm!r}; use one of: {', '.join(ALGORITHM_NAMES)}")
    return preset


def apply_preset(spec: ExperimentSpec, name: str, switch: Callable[[Any, str], Any]) -> ExperimentSpec:
    """``spec`` under preset ``name`` (built-in or a shipped file); ``switch`` changes the learner kind
    keeping the shared hyperparameters (:func:`ldectl.specs.resolve.switch_algorithm`)."""
    if name in PRESETS:
        return PRESETS[name](spec)
    if name.endswith((".yaml", ".yml")) or "/" in name:
        path = Path(name)
        if not path.is_file():
            raise SpecError(name, "file not found", "check the path of the preset file")
    else:
        path = library_dir("presets") / f"{name}.yaml"
        if not path.is_file():
            raise UsageError(f"unknown preset {name!r}", "--preset", f"use one of: {', '.join(preset_names())}, or a preset file")
    preset = load_preset_file(path)
    if spec.algorithm.kind != preset.algorithm:
        spec = revalidate(spec, f"--preset {name}", algorithm=switch(spec.algorithm, preset.algorithm))
    return with_values(spec, preset.values, f"preset {path}")


def with_values(spec: ExperimentSpec, values: dict[str, Any], where: str) -> ExperimentSpec:
    """``spec`` with each dotted field of ``values`` set, validated as a whole."""
    data = spec.model_dump(mode="python")
    for path, value in values.items():
        node = data
        parts = path.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise SpecError(where, path, f"'{part}' is not a section of the experiment")
            node = node[part]
        node[parts[-1]] = value
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where) from None
