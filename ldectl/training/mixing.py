"""The formation and scenario mixes of a run, resolved, and the per-episode draw (docs/swarm-sizes.md).

:class:`Mixture` holds the concrete member formations and scenarios of an
experiment (generated families expanded, references loaded) with their
weights and curriculum thresholds, builds the mixed :class:`~ldectl.sim.World`
and draws each episode's (formation, scenario) pair. A draw is a pure
function of the episode seed and the run's progress at the reset (the
stateless hash of :mod:`ldectl.sim.hashing`), so the same seed draws the same
members on every machine and a resumed run draws what the uninterrupted one
would; the world's tape also records each slot's pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ldectl.sim import World
from ldectl.sim.hashing import STREAM_FORMATION_DRAW, STREAM_SCENARIO_DRAW, combine, seed_key, uniform
from ldectl.specs.experiment import ExperimentSpec


@dataclass(frozen=True)
class _Members:
    specs: list[Any]
    weights: np.ndarray
    from_progress: np.ndarray
    draw: str

    def pick(self, seeds: torch.Tensor, progress: float, stream: int) -> torch.Tensor:
        """Member index (k,) int64 of each episode seed at ``progress`` in [0, 1]."""
        k = seeds.numel()
        if len(self.specs) == 1:
            return torch.zeros(k, dtype=torch.int64)
        weights = self.weights if self.draw != "uniform" else np.ones(len(self.specs))
        if self.draw == "curriculum":
            weights = np.where(self.from_progress <= progress, weights, 0.0)
        edges = np.cumsum(weights) / weights.sum()
        u = uniform(combine(seed_key(seeds.to(torch.int64)), stream)).numpy()
        index = np.searchsorted(edges, u, side="right")
        return torch.as_tensor(np.minimum(index, len(self.specs) - 1), dtype=torch.int64)

    def names(self) -> list[str]:
        return [getattr(spec, "name", None) or f"member-{k}" for k, spec in enumerate(self.specs)]


class Mixture:
    """The resolved mixes of ``spec`` (its scenario, formation and mix members inline, see
    :func:`ldectl.specs.resolve.inline_specs`); without mixes, one member each."""

    def __init__(self, spec: ExperimentSpec) -> None:
        self.spec = spec
        if spec.formations is not None:
            pairs = [pair for member in spec.formations.members for pair in member.expand()]
            self.formations = _Members(
                [f for f, _ in pairs], np.array([w for _, w in pairs]),
                np.array([m.from_progress for m in spec.formations.members for _ in m.expand()]), spec.formations.draw,
            )
        else:
            self.formations = _Members([spec.formation], np.ones(1), np.zeros(1), "uniform")
        if spec.scenarios is not None:
            members = spec.scenarios.members
            self.scenarios = _Members(
                [m.scenario for m in members], np.array([m.weight for m in members]),
                np.array([m.from_progress for m in members]), spec.scenarios.draw,
            )
        else:
            self.scenarios = _Members([spec.scenario], np.ones(1), np.zeros(1), "uniform")
        if any(isinstance(x, str) for x in self.formations.specs + self.scenarios.specs):
            raise TypeError("Mixture needs the mix members inline (resolve the spec first)")

    @property
    def mixed(self) -> bool:
        return spec_is_mixed(self.spec)

    @property
    def varies_size(self) -> bool:
        return len({f.n_slots for f in self.formations.specs}) > 1

    @property
    def largest(self) -> int:
        return max(f.n_slots for f in self.formations.specs)

    def world(self, num_envs: int, device: torch.device | str) -> World:
        """The batched world of the run: a plain one without mixes (bit for bit the world of before)."""
        spec = self.spec
        if not self.mixed:
            return World(spec.scenario, spec.formation, num_envs, device=device)
        return World(spec.scenario, spec.formation, num_envs, device=device,
                     formations=self.formations.specs, scenarios=self.scenarios.specs)

    def draw(self, seeds: torch.Tensor, progress: float) -> torch.Tensor | None:
        """(k, 2) int64 (formation, scenario) members of the episodes ``seeds`` at ``progress``; None unmixed."""
        if not self.mixed:
            return None
        seeds = seeds.cpu()
        return torch.stack([self.formations.pick(seeds, progress, STREAM_FORMATION_DRAW),
                            self.scenarios.pick(seeds, progress, STREAM_SCENARIO_DRAW)], dim=1)

    def counts(self, choices: torch.Tensor) -> dict[str, dict[str, int]]:
        """How many of the episodes ``choices`` (k, 2) flew each formation and scenario, by name."""
        out: dict[str, dict[str, int]] = {}
        for column, (key, members) in enumerate((("formations", self.formations), ("scenarios", self.scenarios))):
            names = members.names()
            tally: dict[str, int] = {}
            for index in choices[:, column].tolist():
                tally[names[index]] = tally.get(names[index], 0) + 1
            out[key] = tally
        return out


def spec_is_mixed(spec: ExperimentSpec) -> bool:
    """Whether ``spec`` trains on more than one formation or scenario."""
    n_formations = sum(len(m.expand()) for m in spec.formations.members) if spec.formations is not None else 1
    n_scenarios = len(spec.scenarios.members) if spec.scenarios is not None else 1
    return n_formations > 1 or n_scenarios > 1
