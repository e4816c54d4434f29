"""Training over a distribution of formations and scenarios (docs/swarm-sizes.md).

An experiment's ``formations`` and ``scenarios`` sections each list members
and a rule for drawing one per episode:

- ``draw: uniform``: every member equally likely;
- ``draw: weighted``: member k with probability weight_k / Σ weight;
- ``draw: curriculum``: member k joins the draw once the run has spent
  ``from_progress`` of its budget; among the members that have joined, the
  draw follows the weights (equal by default).

A formation member is a shipped name, a path or an inline formation
(``formation:``), or a generated family (``generate: grid`` with
``counts: [9, 25]``): one formation of every count in the range, which share
the member's weight equally. Every draw is a pure function of the episode
seed and the progress at reset (:mod:`ldectl.training.mixing`), so a run is
reproducible and resumes exactly.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ldectl.specs.base import FieldError, SpecModel
from ldectl.specs.formation import FormationSpec
from ldectl.specs.scenario import ScenarioSpec

GENERATED_KINDS = ("grid", "circle", "line", "wedge")
"""Formation kinds with a ``count``: the kinds a generated member may name."""
MAX_MIX_DRONES = 64
"""Largest swarm a generated member may draw (the simulator's tested range is N = 1…64)."""


class _Member(SpecModel):
    weight: float = Field(
        default=1.0, gt=0.0, description="Relative probability of the member under `draw: weighted` or `curriculum` (ours: 1)."
    )
    from_progress: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="Under `draw: curriculum`: the fraction of the budget after which the member joins the draw (ours: 0).",
    )


class FormationMember(_Member):
    """One entry of ``formations.members``: a formation, or a generated family of sizes."""

    formation: str | FormationSpec | None = Field(
        default=None, description="Shipped formation name, a path to a YAML file, or an inline formation."
    )
    generate: Literal["grid", "circle", "line", "wedge"] | None = Field(
        default=None, description="A formation kind with a `count`: the member is one formation of every count in `counts`."
    )
    counts: tuple[int, int] | None = Field(
        default=None, description="With `generate`: the smallest and largest swarm, both included (1…64)."
    )
    spacing: float | None = Field(
        default=None, gt=0.0, description="With `generate`: slot spacing in metres; null keeps the kind's default (4 m)."
    )

    @model_validator(mode="after")
    def _one_source(self) -> FormationMember:
        if (self.formation is None) == (self.generate is None):
            raise FieldError("formation", "give either `formation` (a name, path or inline formation) or `generate` with `counts`")
        if self.generate is None:
            if self.counts is not None or self.spacing is not None:
                raise FieldError("counts", "`counts` and `spacing` go with `generate`; drop them or use `generate`")
            return self
        if self.counts is None:
            raise FieldError("counts", f"`generate: {self.generate}` needs `counts: [smallest, largest]`, e.g. [9, 25]")
        low, high = self.counts
        if not 1 <= low <= high <= MAX_MIX_DRONES:
            raise FieldError("counts", f"counts {list(self.counts)} must satisfy 1 ≤ smallest ≤ largest ≤ {MAX_MIX_DRONES}")
        return self

    def expand(self) -> list[tuple[str | FormationSpec, float]]:
        """The member as (formation reference, weight) pairs: one for a formation, one per count when generated."""
        if self.generate is None:
            assert self.formation is not None
            return [(self.formation, self.weight)]
        from ldectl.specs.formation import formation_adapter

        assert self.counts is not None
        low, high = self.counts
        extra = {} if self.spacing is None else {"spacing": self.spacing}
        share = self.weight / (high - low + 1)
        return [
            (formation_adapter.validate_python({"kind": self.generate, "count": n, "name": f"{self.generate}-{n}", **extra}), share)
            for n in range(low, high + 1)
        ]


class ScenarioMember(_Member):
    """One entry of ``scenarios.members``."""

    scenario: str | ScenarioSpec = Field(description="Shipped scenario name (`random` for the seeded generator), a path, or an inline scenario.")


class _Mix(SpecModel):
    draw: Literal["uniform", "weighted", "curriculum"] = Field(
        default="uniform", description="How each episode's member is drawn: uniform, weighted, or curriculum (ours: uniform)."
    )

    def _check_rule(self, members: list[_Member]) -> None:
        for k, member in enumerate(members):
            if self.draw == "uniform" and member.weight != 1.0:
                raise FieldError(("members", k, "weight"), "a weight is only read with draw: weighted or curriculum; set draw or drop it")
            if self.draw != "curriculum" and member.from_progress != 0.0:
                raise FieldError(("members", k, "from_progress"), "from_progress is only read with draw: curriculum; set draw or drop it")
        if self.draw == "curriculum" and all(member.from_progress > 0.0 for member in members):
            raise FieldError("members", "under draw: curriculum at least one member needs from_progress: 0, or nothing can be drawn at the start")


class FormationMixSpec(_Mix):
    """The formations a run trains on, one drawn per episode (docs/swarm-sizes.md)."""

    members: list[FormationMember] = Field(min_length=1, max_length=256, description="The formations (or generated families).")

    @model_validator(mode="after")
    def _rule(self) -> FormationMixSpec:
        self._check_rule(list(self.members))
        return self


class ScenarioMixSpec(_Mix):
    """The scenarios a run trains on, one drawn per episode (docs/swarm-sizes.md)."""

    members: list[ScenarioMember] = Field(min_length=1, max_length=256, description="The scenarios.")

    @model_validator(mode="after")
    def _rule(self) -> ScenarioMixSpec:
        self._check_rule(list(self.members))
        return self
