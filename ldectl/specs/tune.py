"""The search-space spec of `ldectl tune`: which experiment fields vary, how they are drawn, what is scored.

A tune file is a base experiment (a path, resolved beside the tune file, or
inline) plus a ``space`` of dotted experiment fields (``algorithm.lr_actor``,
``algorithm.shaping.far_gain``, ``training.updates_per_step``), each with a
distribution; the ``objective`` (a held-out score on episodes no training
and no ``best`` selection ever saw); the ``budget`` (trials, frames per
trial) and the ``pruning`` of unpromising trials at their held-out
evaluations. Every trial is an ordinary run of the registry.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, model_validator

from ldectl.errors import SpecError
from ldectl.specs.base import SpecModel, VersionedSpec
from ldectl.specs.experiment import ALGORITHM_SPECS, ExperimentSpec
from ldectl.specs.sweep import ResourcesSpec


class LogUniform(SpecModel):
    """A float drawn log-uniformly from [low, high] (learning rates, gains)."""

    kind: Literal["log_uniform"] = "log_uniform"
    low: float = Field(gt=0.0, description="Lower bound (> 0).")
    high: float = Field(gt=0.0, description="Upper bound.")
    algos: list[str] | None = Field(default=None, description="Learners this field applies to (default: every learner that has it).")

    @model_validator(mode="after")
    def _ordered(self) -> LogUniform:
        if self.low >= self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        return self


class Uniform(SpecModel):
    """A float drawn uniformly from [low, high]."""

    kind: Literal["uniform"] = "uniform"
    low: float = Field(description="Lower bound.")
    high: float = Field(description="Upper bound.")
    algos: list[str] | None = Field(default=None, description="Learners this field applies to (default: every learner that has it).")

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if self.low >= self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        return self


class IntRange(SpecModel):
    """An integer from [low, high], optionally on a log scale or in steps."""

    kind: Literal["int"] = "int"
    low: int = Field(description="Lower bound.")
    high: int = Field(description="Upper bound (inclusive).")
    log: bool = Field(default=False, description="Draw on a log scale (needs low ≥ 1).")
    step: int = Field(default=1, ge=1, description="Spacing of the values.")
    algos: list[str] | None = Field(default=None, description="Learners this field applies to (default: every learner that has it).")

    @model_validator(mode="after")
    def _ordered(self) -> IntRange:
        if self.low >= self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        if self.log and (self.low < 1 or self.step != 1):
            raise ValueError("a log-scale integer needs low ≥ 1 and step 1")
        return self


class Categorical(SpecModel):
    """One of a list of values (numbers, text, true/false, or lists of them)."""

    kind: Literal["categorical"] = "categorical"
    choices: list[Any] = Field(min_length=2, description="The values to choose from.")
    algos: list[str] | None = Field(default=None, description="Learners this field applies to (default: every learner that has it).")


Distribution = Annotated[LogUniform | Uniform | IntRange | Categorical, Field(discriminator="kind")]


class ObjectiveSpec(SpecModel):
    """The score a trial is judged by: completion − collision of its ``best`` checkpoint on held-out episodes.

    The episodes use seeds ``seed + i`` on each scenario: below the training
    seeds and apart from the held-out evaluations that pick ``best``, so the
    objective is measured on episodes neither training nor checkpoint
    selection saw.
    """

    metric: Literal["completion_minus_collision"] = Field(
        default="completion_minus_collision", description="completion_rate − collision_rate (means over the episodes)."
    )
    scenarios: list[str] | None = Field(
        default=None, min_length=1, description="Scenarios flown (shipped names or paths); default: the trial's own scenario."
    )
    random: int | None = Field(default=None, ge=1, description="Instead of `scenarios`, this many seeded random scenarios.")
    episodes: int = Field(default=100, ge=1, le=10_000, description="Episodes per scenario (ours).")
    seed: int = Field(default=3_000_000, ge=0, description="Episode i uses seed + i (ours: apart from eval_seed's range).")
    checkpoint: Literal["best", "last"] = Field(default="best", description="Which checkpoint of the trial is scored.")


class BudgetSpec(SpecModel):
    """The same budget for every learner: how many trials, how many frames each."""

    trials: int = Field(
        default=8, ge=1, le=10_000,
        description="Trials in the study (ours: 8 of the default frames fit about an hour per learner on 2 CPU cores).",
    )
    frames_per_trial: int = Field(
        default=75_000, ge=1,
        description=(
            "Training frames of each trial (ours: a default LDE-MADDPG run on s7 completes nothing before 60k frames and "
            "0.99 at 75k, so a shorter trial scores about 0 whatever its hyperparameters)."
        ),
    )


class PruningSpec(SpecModel):
    """Stopping a trial early at a held-out evaluation when it trails the others there."""

    pruner: Literal["median", "successive_halving", "none"] = Field(default="median", description="Optuna pruner (ours: median).")
    startup_trials: int = Field(default=4, ge=0, description="Trials that are never pruned, so the median has company (ours).")
    warmup_frames: int = Field(
        default=60_000, ge=0,
        description=(
            "Frames before a trial may be pruned (ours: before 60k frames a run that will learn still scores 0 or below, "
            "e.g. −0.19 at 30k for the default LDE-MADDPG run, and the median of untrained trials is 0)."
        ),
    )


class SamplerSpec(SpecModel):
    """Optuna's TPE sampler."""

    kind: Literal["tpe"] = Field(default="tpe", description="Tree-structured Parzen estimator.")
    seed: int = Field(default=0, ge=0, description="Seed of the sampler.")
    startup_trials: int = Field(default=5, ge=1, description="Random trials before TPE models the space (ours).")
    baseline_first: bool = Field(
        default=True,
        description=(
            "The study's first trial runs the base experiment's own values of the space's fields (the learner's "
            "defaults), so the defaults are scored by the same protocol and the best trial is never below them "
            "(ours). A default outside its distribution is sampled instead."
        ),
    )


class TuneSpec(VersionedSpec):
    """A tuning study: base experiment, search space, objective, budget, pruning."""

    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,64}$", description="Study name prefix; the study is <name>-<algorithm>.")
    description: str | None = Field(default=None, description="What this space is for.")
    base: str | ExperimentSpec = Field(default_factory=ExperimentSpec, description="Base experiment: a path or inline.")
    space: dict[str, Distribution] = Field(min_length=1, description="Dotted experiment field → distribution.")
    objective: ObjectiveSpec = Field(default_factory=ObjectiveSpec, description="What a trial is scored by.")
    budget: BudgetSpec = Field(default_factory=BudgetSpec, description="Trials and frames per trial.")
    pruning: PruningSpec = Field(default_factory=PruningSpec, description="Pruning at held-out evaluations.")
    sampler: SamplerSpec = Field(default_factory=SamplerSpec, description="The sampler.")
    resources: ResourcesSpec = Field(
        default_factory=ResourcesSpec, description="What one worker job asks a cluster for (`--executor slurm`), as a sweep's job."
    )

    @model_validator(mode="after")
    def _objective_seeds_apart(self) -> TuneSpec:
        training = (self.base.training if isinstance(self.base, ExperimentSpec) else ExperimentSpec().training)
        held = range(training.eval_seed, training.eval_seed + training.eval_episodes)
        count = self.objective.random if self.objective.random is not None else self.objective.episodes
        mine = range(self.objective.seed, self.objective.seed + count)
        if mine.start < held.stop and held.start < mine.stop:
            raise ValueError(
                f"objective seeds from {mine.start} overlap the held-out evaluation seeds {held.start}..{held.stop - 1}; "
                "move objective.seed"
            )
        if mine.stop > training.train_seed_offset:
            raise ValueError("objective seeds reach the training seeds; lower objective.seed")
        return self


def field_at(model: type[BaseModel], path: str) -> Any:
    """The pydantic field of ``model`` at dotted ``path``; SpecError naming the path if there is none."""
    parts = path.split(".")
    current: Any = model
    for depth, part in enumerate(parts):
        fields = getattr(current, "model_fields", None)
        if not fields or part not in fields:
            known = ", ".join(sorted(fields)) if fields else "(not a section)"
            raise SpecError(f"space field '{path}'", ".".join(parts[: depth + 1]), f"no such field; known here: {known}")
        info = fields[part]
        if depth == len(parts) - 1:
            return info
        current = _model_of(info.annotation)
    raise SpecError(f"space field '{path}'", path, "empty path")


def _model_of(annotation: Any) -> Any:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


def applicable_space(spec: TuneSpec, algo: str) -> dict[str, Distribution]:
    """The space for learner ``algo``: fields it has (an ``algorithm.`` path must exist in its model).

    Raises:
        SpecError: a path that exists nowhere, or names a learner that is not one.
    """
    model = ALGORITHM_SPECS.get(algo)
    if model is None:
        raise SpecError(f"algorithm '{algo}'", "--algo", f"use one of: {', '.join(ALGORITHM_SPECS)}")
    out: dict[str, Distribution] = {}
    for path, dist in spec.space.items():
        if dist.algos is not None:
            unknown = sorted(set(dist.algos) - set(ALGORITHM_SPECS))
            if unknown:
                raise SpecError(f"space field '{path}'", "algos", f"unknown learners {unknown}; use names from {', '.join(ALGORITHM_SPECS)}")
            if algo not in dist.algos:
                continue
        if path.startswith("algorithm."):
            if not any(_has(m, path[len("algorithm."):]) for m in ALGORITHM_SPECS.values()):
                field_at(model, path[len("algorithm."):])  # raises, naming the path
            if not _has(model, path[len("algorithm."):]):
                continue  # another learner's field (β for LDE-MADDPG, say)
        else:
            field_at(ExperimentSpec, path)
        out[path] = dist
    return out


def _has(model: type[BaseModel], path: str) -> bool:
    try:
        field_at(model, path)
    except SpecError:
        return False
    return True


def check_tune_space(spec: TuneSpec, path: Any = None) -> None:
    """Every space field exists for some learner and names only known learners (what `validate` checks).

    Raises:
        SpecError: naming the file, the field and the fix.
    """
    algo = spec.base.algorithm.kind if isinstance(spec.base, ExperimentSpec) else None
    try:
        for name in [algo] if algo else list(ALGORITHM_SPECS):
            applicable_space(spec, name)
    except SpecError as exc:
        raise SpecError(str(path) if path is not None else "tune spec", "space", exc.line()) from None
