"""Sweep specs: a grid of experiments from one file (``ldectl sweep``, ``ldectl report``).

A sweep names a *base* experiment (inline, or a path read beside the sweep
file) and one or more *grids*. Each grid varies the base along its *axes*
(learner, scenario, formation, seed, reward preset, and any dotted field such
as ``algorithm.batch_size``); every combination is one *cell*, minus the
cells an ``exclude`` rule matches, plus the ones ``include`` adds. A cell is
one training run in the registry, followed by its grid's *evaluation plan*.
A grid's ``role`` says which part of the report it feeds: the learner
comparison, the reward ablation, or the swarm-size generalisation.
``resources`` is what one job asks a cluster for. Expanding a sweep into
cells lives in :mod:`ldectl.sweep.cells`.
"""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from ldectl.specs.base import FieldError, SpecModel, VersionedSpec
from ldectl.specs.experiment import ALGORITHM_SPECS
from ldectl.specs.formation import FormationSpec
from ldectl.specs.scenario import REWARD_PRESETS, ScenarioSpec

NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
"""Sweep and grid names: short, and safe inside a run label (no dots: those separate the label's parts)."""

AXIS_NAMES: tuple[str, ...] = ("algorithm", "scenario", "formation", "reward", "seed")
"""The named axes, in the order they appear in a cell's label; dotted fields (``set``) follow them."""

OWN = "own"
"""In an evaluation plan: the cell's own training scenario or formation."""

ALL_PAPER = "all-paper"
"""In an evaluation plan: the eight scenarios of the paper's comparison, s1 to s8."""


class AxesSpec(SpecModel):
    """The values a grid runs through; an axis left out keeps the base experiment's value."""

    algorithm: list[str] | None = Field(
        default=None, min_length=1, description="Learners (`--algo` names); a learner keeps the base's shared hyperparameters."
    )
    scenario: list[str | ScenarioSpec] | None = Field(
        default=None, min_length=1, description="Training scenarios: shipped names, paths (read beside the sweep file) or inline specs."
    )
    formation: list[str | FormationSpec] | None = Field(
        default=None, min_length=1, description="Training formations: shipped names, paths or inline specs."
    )
    reward: list[Literal["A", "B", "C", "D", "E"]] | None = Field(
        default=None, min_length=1, description="Reward ablation presets of paper table 5 (sets `scenario.reward.preset`)."
    )
    seed: list[int] | None = Field(default=None, min_length=1, description="Experiment seeds; one run per seed.")
    set: dict[str, list[Any]] = Field(
        default_factory=dict,
        description="Any other field by its dotted path in the experiment, with the values to run through, e.g. "
        "`algorithm.batch_size: [64, 512]` or `scenario.episode.t_max: [20, 40]`.",
    )

    @field_validator("algorithm")
    @classmethod
    def _known_learners(cls, names: list[str] | None) -> list[str] | None:
        for i, name in enumerate(names or []):
            if name not in ALGORITHM_SPECS:
                raise FieldError(i, f"unknown learner {name!r}; this ldectl trains {', '.join(ALGORITHM_SPECS)}")
        return names

    @field_validator("seed")
    @classmethod
    def _seeds(cls, seeds: list[int] | None) -> list[int] | None:
        for i, seed in enumerate(seeds or []):
            if seed < 0:
                raise FieldError(i, f"seed {seed} is negative; seeds are 0 or more")
        return seeds

    @field_validator("set")
    @classmethod
    def _dotted(cls, fields: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in fields.items():
            _check_dotted(key)
            if not isinstance(values, list) or not values:
                raise FieldError(key, "give a non-empty list of values to run through")
        return fields

    @model_validator(mode="after")
    def _distinct(self) -> AxesSpec:
        for name in ("algorithm", "reward", "seed"):
            values = getattr(self, name) or []
            if len(set(values)) != len(values):
                raise FieldError(name, f"{values} repeats a value; give each once")
        return self

    def varied(self) -> list[str]:
        """Names of the axes this grid runs through (named axes first, then dotted fields)."""
        return [name for name in AXIS_NAMES if getattr(self, name) is not None] + list(self.set)


def _check_dotted(key: str) -> None:
    parts = key.split(".")
    if not all(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", p) for p in parts):
        raise FieldError(key, "a field path is dot-separated field names, e.g. algorithm.batch_size")
    if parts[0] in ("name", "spec_version"):
        raise FieldError(key, f"`{parts[0]}` is set by the sweep itself")


class EvaluationSpec(SpecModel):
    """One line of a grid's evaluation plan: what every trained cell is flown on afterwards.

    ``scenario`` and ``formation`` take ``own`` (the cell's training one), a
    shipped name or a path; ``scenario: all-paper`` is s1 to s8. A list flies
    each entry. ``random: N`` flies N seeded random scenarios instead.
    """

    scenario: str | list[str] = Field(default=OWN, description="`own`, `all-paper`, a shipped name or a path; or a list of them.")
    random: int | None = Field(default=None, ge=1, description="Fly this many seeded random scenarios (one episode each) instead.")
    formation: str | list[str] = Field(default=OWN, description="`own`, a shipped name or a path; or a list of them.")
    episodes: int = Field(default=100, ge=1, description="Episodes per scenario, as `ldectl eval` flies by default (ours).")
    seed: int = Field(default=0, ge=0, description="Seed of the first episode; episode i uses seed + i.")
    checkpoint: Literal["best", "last"] = Field(default="best", description="Which checkpoint of the run is flown.")

    @model_validator(mode="after")
    def _random_alone(self) -> EvaluationSpec:
        if self.random is not None and self.scenario != OWN:
            raise FieldError("random", "`random` flies random scenarios; leave `scenario` out")
        if self.random is not None and "episodes" in self.model_fields_set:
            raise FieldError("episodes", "`random: N` already flies N episodes; leave `episodes` out")
        return self

    def scenarios(self) -> list[str]:
        names = [self.scenario] if isinstance(self.scenario, str) else list(self.scenario)
        out: list[str] = []
        for name in names:
            out.extend(f"s{i}" for i in range(1, 9)) if name == ALL_PAPER else out.append(name)
        return list(dict.fromkeys(out))

    def formations(self) -> list[str]:
        return list(dict.fromkeys([self.formation] if isinstance(self.formation, str) else self.formation))


class GridSpec(SpecModel):
    """One grid of the sweep: axes, rules that drop or add cells, and the evaluation plan."""

    role: Literal["comparison", "ablation", "generalisation"] | None = Field(
        default=None,
        description="The report section the grid feeds: `comparison` (learners per scenario, the random-scenario table), "
        "`ablation` (reward presets), `generalisation` (flown on other swarm sizes); none: learning curves only.",
    )
    axes: AxesSpec = Field(default_factory=AxesSpec, description="The values the grid runs through.")
    set: dict[str, Any] = Field(
        default_factory=dict, description="Fields every cell of this grid changes from the base, by dotted path (`budget.steps: 1000`)."
    )
    exclude: list[dict[str, Any]] = Field(
        default_factory=list,
        description="Cells to drop: each rule maps axis names to a value (or a list of values); a cell matching every key is dropped.",
    )
    include: list[dict[str, Any]] = Field(
        default_factory=list, description="Extra cells, each a mapping of axis names to values; axes left out keep the base's value."
    )
    evaluate: list[EvaluationSpec] = Field(
        default_factory=lambda: [EvaluationSpec()],
        description="What each cell is flown on once trained (default: its own scenario and formation, 100 episodes).",
    )

    @field_validator("set")
    @classmethod
    def _dotted(cls, fields: dict[str, Any]) -> dict[str, Any]:
        for key in fields:
            _check_dotted(key)
        return fields

    @model_validator(mode="after")
    def _rules_name_axes(self) -> GridSpec:
        known = set(AXIS_NAMES) | set(self.axes.set)
        for field in ("exclude", "include"):
            for i, rule in enumerate(getattr(self, field)):
                if not rule:
                    raise FieldError((field, i), "an empty rule; name at least one axis")
                for key in rule:
                    if key not in known and not (field == "include" and _is_dotted(key)):
                        raise FieldError((field, i, key), f"not an axis of this grid; use one of {', '.join(sorted(known))}")
                algo = rule.get("algorithm")
                for name in algo if isinstance(algo, list) else [algo] if algo is not None else []:
                    if name not in ALGORITHM_SPECS:
                        raise FieldError((field, i, "algorithm"), f"unknown learner {name!r}; this ldectl trains "
                                         f"{', '.join(ALGORITHM_SPECS)}")
                reward = rule.get("reward")
                for preset in reward if isinstance(reward, list) else [reward] if reward is not None else []:
                    if preset not in REWARD_PRESETS:
                        raise FieldError((field, i, "reward"), f"unknown reward preset {preset!r}; use one of A, B, C, D, E")
        return self


def _is_dotted(key: str) -> bool:
    try:
        _check_dotted(key)
    except FieldError:
        return False
    return "." in key


class ResourcesSpec(SpecModel):
    """What one job (one cell) asks a cluster for; ``cpus`` is also each local worker's thread count."""

    cpus: int = Field(default=2, ge=1, description="CPU cores per job, and torch threads per run (ours: a default run's 2 cores).")
    gpus: int = Field(default=0, ge=0, description="GPUs per job (the runs pick CUDA when the spec's device is auto).")
    mem_gb: float = Field(default=4.0, gt=0.0, description="Memory per job in GB (ours: a default run peaks near 1 GB).")
    time_min: int = Field(
        default=60, ge=1, description="Time limit per job in minutes; a job stopped at the limit is checkpointed and requeued (ours)."
    )
    partition: str | None = Field(default=None, description="SLURM partition; none: the cluster's default.")
    account: str | None = Field(default=None, description="SLURM account to charge; none: the user's default.")
    max_parallel: int | None = Field(default=None, ge=1, description="At most this many jobs of the array run at once.")
    signal_delay_s: int = Field(
        default=120, ge=10, description="SLURM sends SIGUSR2 this many seconds before the time limit, time to checkpoint (ours)."
    )
    sbatch: list[str] = Field(
        default_factory=list,
        description="Extra `#SBATCH` lines, each `--key=value` or `--flag`, e.g. `--qos=normal`, `--constraint=avx2`.",
    )

    @field_validator("sbatch")
    @classmethod
    def _sbatch_lines(cls, lines: list[str]) -> list[str]:
        for i, line in enumerate(lines):
            if not re.fullmatch(r"--[A-Za-z][A-Za-z0-9-]*(=\S.*)?", line.strip()):
                raise FieldError(i, f"{line!r} is not `--key=value` or `--flag`")
        return lines

    def sbatch_parameters(self) -> dict[str, Any]:
        """The extra lines as ``{key: value}`` (``True`` for a bare flag)."""
        out: dict[str, Any] = {}
        for line in self.sbatch:
            key, _, value = line.strip()[2:].partition("=")
            out[key] = value if value else True
        return out


class SweepSpec(VersionedSpec):
    """A sweep: the base experiment, its grids, and the resources of one job."""

    kind: Literal["sweep"] = Field(description="Marks the file as a sweep (`ldectl validate` tells files apart by it).")
    name: str = Field(description="The sweep's name: the first part of every cell's run label ([A-Za-z0-9_-], at most 40).")
    description: str | None = Field(default=None, description="What the sweep is for.")
    base: str | dict[str, Any] = Field(
        default_factory=dict,
        description="The experiment every cell starts from: inline (an experiment spec's fields) or a path to an "
        "experiment file, read beside the sweep file.",
    )
    grids: dict[str, GridSpec] = Field(min_length=1, description="The grids by name; cells of all grids form the sweep.")
    resources: ResourcesSpec = Field(default_factory=ResourcesSpec, description="What one job asks for.")
    references: list[str] = Field(
        default_factory=lambda: ["straight", "apf"],
        description="Controllers the report flies on the same episodes as reference rows (ours).",
    )

    @field_validator("name")
    @classmethod
    def _name(cls, name: str) -> str:
        if not NAME_RE.match(name):
            raise ValueError(f"sweep name {name!r} must be 1-40 characters from A-Z a-z 0-9 _ -")
        return name

    @field_validator("grids")
    @classmethod
    def _grid_names(cls, grids: dict[str, GridSpec]) -> dict[str, GridSpec]:
        for name in grids:
            if not NAME_RE.match(name):
                raise FieldError(name, f"grid name {name!r} must be 1-40 characters from A-Z a-z 0-9 _ -")
        return grids
