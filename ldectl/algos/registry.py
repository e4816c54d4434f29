"""Name → builder dicts for everything that can fly a swarm.

Keys are the strings used in specs (``algorithm.kind``) and on the command line.

- ``ALGORITHMS``: learners, each built by
  ``builder(algo_spec, drone_spec, observation_spec, num_agents, device, *, seed=None, dt=...)``.
- ``CONTROLLERS``: non-learning controllers (``straight``, ``apf``, later
  ``cbf``), each built by ``factory(scenario) -> policy``; the dict lives in
  :mod:`ldectl.algos.controllers` and is re-exported here so both kinds of
  name resolve from one module.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ldectl.algos.controllers import CONTROLLERS
from ldectl.algos.maddpg_family import DEFAULT_DT, MaddpgFamily, MaddpgFamilySpec, build_maddpg_family
from ldectl.specs.scenario import DroneSpec, ObservationSpec

AlgorithmBuilder = Callable[..., MaddpgFamily]

ALGORITHMS: dict[str, AlgorithmBuilder] = {
    "lde-maddpg": build_maddpg_family,
    "gat-maddpg": build_maddpg_family,
    "maddpg": build_maddpg_family,
}

__all__ = ["ALGORITHMS", "CONTROLLERS", "AlgorithmBuilder", "build_algorithm"]


def build_algorithm(
    algo_spec: MaddpgFamilySpec,
    drone_spec: DroneSpec,
    obs_spec: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float = DEFAULT_DT,
) -> MaddpgFamily:
    """Build the learner named by ``algo_spec.kind``; ``dt`` is the scenario's time step."""
    try:
        builder = ALGORITHMS[algo_spec.kind]
    except KeyError:
        raise ValueError(f"unknown algorithm {algo_spec.kind!r}; known: {', '.join(sorted(ALGORITHMS))}") from None
    return builder(algo_spec, drone_spec, obs_spec, num_agents, device, seed=seed, dt=dt)
