"""Expanding a sweep spec into cells: one resolved experiment, label and evaluation plan each.

A cell's experiment is built as ``ldectl train`` would build it: the base
(its scenario and formation read beside the base file), then the grid's
learner (keeping the shared hyperparameters, as ``--algo`` does), scenario,
formation and seed, then the reward preset and the dotted fields, and the
result is validated as a whole. The cell's *label* is readable and
deterministic: ``<sweep>.<grid>.<value of each varied axis>.<hash>``, the
hash being the first 8 hex digits of SHA-256 over the resolved spec, so
the same file always gives the same labels and a changed cell gets a new
one (cells with the same hash are the same experiment, and share a run).
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from ldectl.errors import SpecError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.loading import (
    build,
    library_dir,
    load_experiment,
    load_formation,
    load_scenario,
    read_yaml,
    resolve_path,
    spec_label,
    to_yaml,
    validation_error,
)
from ldectl.specs.presets import revalidate
from ldectl.specs.resolve import inline_specs, switch_algorithm
from ldectl.specs.sweep import AXIS_NAMES, OWN, EvaluationSpec, GridSpec, SweepSpec

MAX_LABEL = 128
HASH_CHARS = 8


@dataclass(frozen=True)
class PlannedEval:
    """One evaluation of a cell's run: the episode set and how ``evaluate_named`` is asked for it.

    ``scenario_ref``/``formation_ref`` are ``None`` for the run's own; the
    labels are what the stored evaluation is named by.
    """

    scenario: str
    formation: str
    episodes: int
    seed: int
    random: bool
    checkpoint: str
    scenario_ref: str | None = None
    formation_ref: str | None = None

    def key(self) -> str:
        kind = "random" if self.random else self.scenario
        return f"{kind}/{self.formation}/{self.episodes}@{self.seed}/{self.checkpoint}"

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "formation": self.formation, "episodes": self.episodes, "seed": self.seed,
                "random": self.random, "checkpoint": self.checkpoint}


@dataclass
class Cell:
    """One training run of the sweep and its evaluation plan."""

    grid: str
    role: str | None
    values: dict[str, Any]
    """Axis name -> the cell's value (display form: names, labels, numbers)."""
    label: str
    spec: ExperimentSpec
    evals: list[PlannedEval] = field(default_factory=list)

    @property
    def algo(self) -> str:
        return self.spec.algorithm.kind

    @property
    def scenario(self) -> str:
        return spec_label(self.spec.scenario)

    @property
    def formation(self) -> str:
        return spec_label(self.spec.formation)

    @property
    def seed(self) -> int:
        return self.spec.seed

    def describe(self) -> dict[str, Any]:
        return {"label": self.label, "grid": self.grid, "role": self.role, "values": self.values, "algo": self.algo,
                "scenario": self.scenario, "formation": self.formation, "seed": self.seed,
                "reward": self.spec.scenario.reward.preset, "budget": self.spec.budget.model_dump(exclude_none=True),
                "evals": [e.to_json() for e in self.evals]}


@dataclass
class Sweep:
    """A loaded sweep: the spec, where it was read from, and its cells in grid order."""

    spec: SweepSpec
    path: Path
    cells: list[Cell]

    @property
    def name(self) -> str:
        return self.spec.name

    def cell(self, label: str) -> Cell:
        for cell in self.cells:
            if cell.label == label:
                return cell
        raise SpecError(f"cell {label!r}", str(self.path), "list the cells with `ldectl sweep run --dry-run`")


def load_sweep(path: Path) -> Sweep:
    """Read, validate and expand a sweep file.

    Raises:
        SpecError: the file, its base experiment, or a cell is invalid.
    """
    where = str(path)
    data = read_yaml(path)
    spec = build(data, "sweep", where)
    if not isinstance(spec, SweepSpec):  # build() returns the model of the kind asked for
        raise SpecError(where, "(top level)", "not a sweep spec")
    return Sweep(spec, path, expand(spec, path.parent, where))


def expand(spec: SweepSpec, folder: Path, where: str) -> list[Cell]:
    """Every cell of every grid, in file order; labels are unique across the sweep."""
    base = _base_experiment(spec.base, folder, where)
    cells: list[Cell] = []
    seen: dict[str, str] = {}
    for grid_name, grid in spec.grids.items():
        for values in _grid_values(grid):
            cell = _make_cell(spec.name, grid_name, grid, values, base, folder, where)
            if cell.label in seen:
                if seen[cell.label] == grid_name:
                    continue  # an `include` repeating a grid cell
                raise SpecError(where, f"grids.{grid_name}", f"cell {cell.label} is also in grid {seen[cell.label]}; "
                                "drop it from one of them")
            seen[cell.label] = grid_name
            cells.append(cell)
    return cells


def _base_experiment(base: str | dict[str, Any], folder: Path, where: str) -> ExperimentSpec:
    if isinstance(base, str):
        path = Path(base) if Path(base).is_absolute() else folder / base
        try:
            return inline_specs(load_experiment(path), base_dir=path.parent, where=str(path))
        except SpecError as exc:
            raise SpecError(where, "base", exc.line()) from None
    try:
        spec = ExperimentSpec.model_validate(base)
    except ValidationError as exc:
        error = validation_error(exc, where, base)
        raise SpecError(where, f"base.{error.where}", error.fix) from None
    return inline_specs(spec, base_dir=folder, where=f"{where}: base")


def _grid_values(grid: GridSpec) -> list[dict[str, Any]]:
    """The axis values of each cell: the product of the axes, minus excluded, plus included (in that order)."""
    axes = grid.axes
    names = axes.varied()
    lists = [axes.set[name] if name in axes.set else getattr(axes, name) for name in names]
    combos = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*lists)] if names else [{}]
    kept = [c for c in combos if not any(_matches(rule, c) for rule in grid.exclude)]
    return kept + [dict(rule) for rule in grid.include]


def _matches(rule: Mapping[str, Any], values: Mapping[str, Any]) -> bool:
    for key, wanted in rule.items():
        options = wanted if isinstance(wanted, list) else [wanted]
        if key not in values or not any(_display(values[key]) == _display(o) for o in options):
            return False
    return True


def _display(value: Any) -> Any:
    """An axis value as a cell shows it: a spec's name (or ``inline``), else the value itself."""
    if isinstance(value, BaseModel):
        return getattr(value, "name", None) or "inline"
    if isinstance(value, dict) and ("obstacles" in value or "kind" in value or "slots" in value):
        return value.get("name") or "inline"
    if isinstance(value, str) and value.endswith((".yaml", ".yml")):
        return spec_label(value)
    return value


def _make_cell(
    sweep: str, grid_name: str, grid: GridSpec, values: dict[str, Any], base: ExperimentSpec, folder: Path, where: str
) -> Cell:
    at = f"grids.{grid_name}"
    inner = "experiment"  # the outer error names the file, the grid and the cell
    spec = base
    try:
        if "algorithm" in values:
            spec = revalidate(spec, inner, algorithm=switch_algorithm(spec.algorithm, str(values["algorithm"])))
        changes: dict[str, Any] = {}
        for axis, loader in (("scenario", load_scenario), ("formation", load_formation)):
            if axis in values:
                changes[axis] = _load_ref(values[axis], loader, axis, folder)
        if "seed" in values:
            changes["seed"] = values["seed"]
        if changes:
            spec = revalidate(spec, inner, **changes)
        spec = inline_specs(spec, base_dir=folder, where=inner)
        fields = dict(grid.set)
        if "reward" in values:
            fields.update({"scenario.reward.preset": values["reward"], "scenario.reward.terms": None})
        fields.update({k: v for k, v in values.items() if k not in AXIS_NAMES})
        spec = _set_fields(spec, fields, inner)
    except SpecError as exc:
        raise SpecError(where, f"{at} cell {_short(values)}", exc.line()) from None
    shown = {k: _display(v) for k, v in values.items()}
    label = _label(sweep, grid_name, shown, spec)
    cell = Cell(grid_name, grid.role, shown, label, spec.model_copy(update={"name": label}))
    cell.evals = _plan(grid.evaluate, cell, folder, where, at)
    return cell


def _load_ref(ref: Any, loader: Any, axis: str, folder: Path) -> BaseModel:
    if isinstance(ref, str):
        model = loader(ref, folder)
        return model if getattr(model, "name", None) else model.model_copy(update={"name": spec_label(ref)})
    if isinstance(ref, BaseModel):
        return ref
    return build(ref, axis, axis)


def _set_fields(spec: ExperimentSpec, fields: Mapping[str, Any], where: str) -> ExperimentSpec:
    """``spec`` with each dotted field set (nested mappings created as needed), validated as a whole."""
    if not fields:
        return spec
    data = spec.model_dump(mode="python")
    for key, value in fields.items():
        *parents, leaf = key.split(".")
        node = data
        for part in parents:
            child = node.get(part) if isinstance(node, dict) else None
            if not isinstance(child, dict):
                raise SpecError(where, key, f"`{part}` is not a group of fields in the experiment")
            node = child
        if not isinstance(node, dict):
            raise SpecError(where, key, "not a field of the experiment")
        node[leaf] = value
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where, data) from None


def _label(sweep: str, grid: str, shown: Mapping[str, Any], spec: ExperimentSpec) -> str:
    digest = hashlib.sha256(to_yaml(spec.model_copy(update={"name": None})).encode()).hexdigest()[:HASH_CHARS]
    parts = [sweep, grid]
    for key, value in shown.items():
        text = f"seed{value}" if key == "seed" else f"{key.rsplit('.', 1)[-1]}{value}" if key not in AXIS_NAMES[:4] else str(value)
        parts.append(re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "x")
    head = ".".join(parts)[: MAX_LABEL - HASH_CHARS - 1].rstrip(".")
    return f"{head}.{digest}"


def _short(values: Mapping[str, Any]) -> str:
    return "{" + ", ".join(f"{k}={_display(v)}" for k, v in values.items()) + "}"


def _plan(items: list[EvaluationSpec], cell: Cell, folder: Path, where: str, at: str) -> list[PlannedEval]:
    planned: dict[str, PlannedEval] = {}
    for i, item in enumerate(items):
        formations = [_ref(f, "formations", folder, where, f"{at}.evaluate.{i}.formation") for f in item.formations()]
        if item.random is not None:
            scenarios: list[str | None] = ["random"]
        else:
            scenarios = [_ref(s, "scenarios", folder, where, f"{at}.evaluate.{i}.scenario") for s in item.scenarios()]
        for scenario_ref in scenarios:
            for formation_ref in formations:
                entry = PlannedEval(
                    scenario="random" if item.random is not None else (spec_label(scenario_ref) if scenario_ref else cell.scenario),
                    formation=spec_label(formation_ref) if formation_ref else cell.formation,
                    episodes=item.random if item.random is not None else item.episodes,
                    seed=item.seed, random=item.random is not None, checkpoint=item.checkpoint,
                    scenario_ref=None if item.random is not None else scenario_ref, formation_ref=formation_ref,
                )
                planned.setdefault(entry.key(), entry)
    return list(planned.values())


def _ref(ref: str, which: str, folder: Path, where: str, at: str) -> str | None:
    """``None`` for ``own``; a shipped name as it is; a path made absolute (read beside the sweep file first)."""
    if ref == OWN:
        return None
    try:
        path = resolve_path(ref, which, folder)
    except SpecError as exc:
        raise SpecError(where, at, exc.line()) from None
    return ref if path.parent == library_dir(which) else str(path.resolve())
