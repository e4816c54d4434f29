"""The one place that turns flags, files and presets into resolved specs.

Everything that trains, evaluates or builds an environment comes through here:

- :func:`resolve_experiment`: what ``ldectl train`` trains. Precedence, lowest
  first: the :class:`ExperimentSpec` defaults, the ``--config`` file,
  ``--algo`` (a new kind keeps the shared hyperparameters the config sets; the
  local critic's β, λ and reward restart from the new kind's defaults), a named
  preset, then every other flag. The result has its scenario and formation
  inline, so a run's ``spec.yaml`` is self-contained.
- :func:`inline_specs`: an experiment with its scenario and formation loaded
  and named. A relative path in an experiment file is looked up beside that
  file first (``base_dir``), then in the working directory; a path given on
  the command line is the user's, relative to the working directory.
- :func:`resolve_pair`: a scenario (with keyword overrides) and a formation,
  checked as a pair; the adapters and the evaluation runner use it.
- :func:`spec_from_text`: the experiment stored in a run or a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, TypeAdapter, ValidationError

from ldectl.errors import CheckpointError, SpecError, UsageError, clip_repr
from ldectl.names import LABEL_RULE, label_problem
from ldectl.specs.checks import check_learner_takes_mix, check_mixable, check_pair, check_training_batches
from ldectl.specs.experiment import ALGORITHM_NAMES, ALGORITHM_SPECS, AlgorithmSpec, BudgetSpec, ExperimentSpec
from ldectl.specs.loading import load_experiment, load_formation, load_scenario, parse_yaml_text, spec_label, validation_error
from ldectl.specs.presets import apply_preset, revalidate
from ldectl.specs.scenario import scenario_adapter

_algorithm_adapter: TypeAdapter[AlgorithmSpec] = TypeAdapter(AlgorithmSpec)
_LOCAL_CRITIC_FIELDS = frozenset({"beta", "lam", "local_reward"})


@dataclass(frozen=True)
class TrainOverrides:
    """What the `train` flags say; ``None`` leaves the spec's value."""

    scenario: str | None = None
    formation: str | None = None
    algo: str | None = None
    seed: int | None = None
    steps: int | None = None
    episodes: int | None = None
    device: str | None = None
    name: str | None = None
    preset: str | None = None


def resolve_experiment(config: Path | None, overrides: TrainOverrides | None = None) -> ExperimentSpec:
    """The experiment to train: defaults ← config file ← --algo ← preset ← flags, scenario and formation inline.

    Raises:
        UsageError: contradicting flags, an unknown ``--algo`` or ``--preset``.
        SpecError: an invalid config, scenario or formation.
    """
    overrides = overrides or TrainOverrides()
    if overrides.steps is not None and overrides.episodes is not None:
        raise UsageError("--steps and --episodes both given", "train", "give one budget")
    if overrides.name is not None and (problem := label_problem(overrides.name)) is not None:
        raise UsageError(f"run label {clip_repr(overrides.name)} {problem}", "--name", LABEL_RULE)
    spec = load_experiment(config) if config is not None else ExperimentSpec()
    base_dir = config.parent if config is not None else None
    # the config's own references are read beside it; a flag's are the user's, read from the working directory
    if overrides.scenario is None or overrides.formation is None:
        spec = inline_specs(spec, base_dir=base_dir, where=str(config) if config is not None else "experiment")
    if overrides.algo is not None and overrides.algo != spec.algorithm.kind:
        spec = revalidate(spec, "--algo", algorithm=switch_algorithm(spec.algorithm, overrides.algo))
    if overrides.preset is not None:
        spec = apply_preset(spec, overrides.preset, switch_algorithm)
    changes: dict[str, object] = {}
    for field in ("scenario", "formation", "seed", "device", "name"):
        value = getattr(overrides, field)
        if value is not None:
            changes[field] = value
    if overrides.steps is not None:
        changes["budget"] = BudgetSpec(steps=overrides.steps)
    elif overrides.episodes is not None:
        changes["budget"] = BudgetSpec(episodes=overrides.episodes)
    if changes:
        spec = revalidate(spec, "train flags", **changes)
    return inline_specs(spec, where="train flags")


def switch_algorithm(current: BaseModel, kind: str) -> BaseModel:
    """The algorithm spec of ``kind`` keeping the shared hyperparameters ``current`` was given (and the GAT's
    shape between GAT kinds); β, λ and the local reward belong to the local critic, so they restart from the new
    kind's defaults.

    Only fields set explicitly (in the config file or by code) travel: a value ``current`` merely defaults to is
    its own kind's default, and the new kind starts from its own (MAPPO's γ is 0.99, LDE-MADDPG's 0.95).
    """
    target = ALGORITHM_SPECS.get(kind)
    if target is None:
        raise UsageError(f"unknown algorithm {kind!r}", "--algo", f"use one of: {', '.join(ALGORITHM_NAMES)}")
    keep = set(target.model_fields) - {"kind"} - _LOCAL_CRITIC_FIELDS
    data = {k: v for k, v in current.model_dump(mode="python", exclude_unset=True).items() if k in keep}
    try:
        return _algorithm_adapter.validate_python({"kind": kind, **data})
    except ValidationError as exc:
        raise validation_error(exc, "--algo") from None


def inline_specs(spec: ExperimentSpec, *, base_dir: Path | None = None, where: str = "experiment") -> ExperimentSpec:
    """``spec`` with its scenario and formation loaded inline, named, and checked as a pair and for its batch
    sizes (:func:`~ldectl.specs.checks.check_training_batches`).

    A scenario or formation without a name takes the label of its reference
    (file stem or shipped name) or its kind.
    """
    scenario, formation = resolve_pair(spec.scenario, spec.formation, base_dir=base_dir, where=where)
    if getattr(scenario, "name", None) is None:
        label = spec_label(spec.scenario) if isinstance(spec.scenario, str) else f"{scenario.kind}-scenario"
        scenario = scenario.model_copy(update={"name": label})
    if getattr(formation, "name", None) is None:
        label = spec_label(spec.formation) if isinstance(spec.formation, str) else f"{formation.kind}-{formation.n_slots}"
        formation = formation.model_copy(update={"name": label})
    if scenario is not spec.scenario or formation is not spec.formation:
        spec = spec.model_copy(update={"scenario": scenario, "formation": formation})
    spec = _inline_mixes(spec, base_dir, where)
    check_training_batches(spec, where)
    return spec


def _inline_mixes(spec: ExperimentSpec, base_dir: Path | None, where: str) -> ExperimentSpec:
    """``spec`` with the members of its formation and scenario mixes and its held-out formations loaded inline
    and named, every member checked against the experiment's scenario (pairs, shared fields) and the learner
    checked to take the mix (:func:`~ldectl.training.mixing.check_learner_takes_mix`)."""

    update: dict[str, Any] = {}
    scenario = spec.scenario
    if spec.scenarios is not None:
        members = []
        for k, member in enumerate(spec.scenarios.members):
            field = f"scenarios.members.{k}.scenario"
            loaded = _load_named(member.scenario, load_scenario, base_dir, where, field)
            check_mixable(scenario, loaded, f"{where}: {field}")
            members.append(member.model_copy(update={"scenario": loaded}))
        update["scenarios"] = spec.scenarios.model_copy(update={"members": members})
    scenario_members = [m.scenario for m in update["scenarios"].members] if "scenarios" in update else [scenario]
    if spec.formations is not None:
        members = []
        for k, member in enumerate(spec.formations.members):
            field = f"formations.members.{k}.formation"
            if member.formation is not None:
                member = member.model_copy(update={"formation": _load_named(member.formation, load_formation, base_dir, where, field)})
            for formation, _ in member.expand():
                for sc in scenario_members:
                    check_pair(sc, formation, where=f"{where}: {field}")
            members.append(member)
        update["formations"] = spec.formations.model_copy(update={"members": members})
    if spec.training.held_out_formations:
        held = []
        for k, ref in enumerate(spec.training.held_out_formations):
            field = f"training.held_out_formations.{k}"
            formation = _load_named(ref, load_formation, base_dir, where, field)
            check_pair(scenario, formation, where=f"{where}: {field}")
            held.append(formation)
        update["training"] = spec.training.model_copy(update={"held_out_formations": held})
    if update:
        spec = spec.model_copy(update=update)
    check_learner_takes_mix(spec, where)
    return spec


def _load_named(ref: Any, load: Any, base_dir: Path | None, where: str, field: str) -> Any:
    """A mix member or held-out formation loaded inline, named after its reference when it has no name."""
    try:
        loaded = load(ref, base_dir)
    except SpecError as exc:
        raise SpecError(where, field, exc.line()) from None
    if getattr(loaded, "name", None) is None:
        label = spec_label(ref) if isinstance(ref, str) else (
            f"{loaded.kind}-{loaded.n_slots}" if hasattr(loaded, "n_slots") else f"{loaded.kind}-scenario"
        )
        loaded = loaded.model_copy(update={"name": label})
    return loaded


def resolve_pair(
    scenario: str | BaseModel,
    formation: str | BaseModel,
    overrides: Mapping[str, Any] | None = None,
    *,
    base_dir: Path | None = None,
    where: str | None = None,
) -> tuple[BaseModel, BaseModel]:
    """The scenario (with ``overrides``) and formation models, checked as a pair.

    With ``where`` (an experiment file), a problem in a referenced file reads
    ``<where>: scenario: <file>: <field>: <message>``.
    """
    parts: list[BaseModel] = []
    for field, ref, load in (("scenario", scenario, load_scenario), ("formation", formation, load_formation)):
        try:
            parts.append(load(ref, base_dir))
        except SpecError as exc:
            if where is None:
                raise
            raise SpecError(where, field, exc.line()) from None
    scenario_spec = apply_overrides(parts[0], overrides or {})
    check_pair(scenario_spec, parts[1], where=where or "experiment")
    return scenario_spec, parts[1]


def apply_overrides(scenario: BaseModel, overrides: Mapping[str, Any]) -> BaseModel:
    """A copy of ``scenario`` with ``overrides`` merged in and validated.

    Keys are scenario fields; nested fields are reached with a dict
    (``episode={"t_max": 20}``) or a dotted key (``{"episode.t_max": 20}``).
    Nested dicts are merged into the existing values, not replaced, and the
    scenario model validates the result, so a misspelled key is an error.

    Raises:
        SpecError: an unknown field or an invalid value.
    """
    if not overrides:
        return scenario
    data = scenario.model_dump(mode="python")
    for key, value in overrides.items():
        path = key.split(".")
        target = data
        for part in path[:-1]:
            node = target.get(part)
            if not isinstance(node, dict):
                node = {}
                target[part] = node
            target = node
        leaf = path[-1]
        if isinstance(value, Mapping) and isinstance(target.get(leaf), dict):
            target[leaf] = _deep_merge(target[leaf], value)
        else:
            target[leaf] = value
    try:
        return scenario_adapter.validate_python(data)
    except ValidationError as exc:
        raise validation_error(exc, "scenario overrides") from None


def _deep_merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def spec_from_text(text: str, where: str) -> ExperimentSpec:
    """The experiment spec stored in a run or a checkpoint, inline and checked.

    Raises:
        CheckpointError: the text is not a spec this version can read.
    """
    data: Any = None
    try:
        data = parse_yaml_text(text, where)
        return inline_specs(ExperimentSpec.model_validate(data), where=where)
    except SpecError as exc:
        reason = exc.line()
    except ValidationError as exc:
        reason = validation_error(exc, where, data).line()
    except Exception as exc:  # a spec this ldectl cannot read: the file is damaged or from another version
        reason = f"{type(exc).__name__}: {exc}"
    raise CheckpointError(f"stored experiment spec is unreadable ({reason})", where, "retrain the run")
