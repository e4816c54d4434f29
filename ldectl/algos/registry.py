"""Name → builder dicts for everything that can fly a swarm.

Keys are the strings used in specs (``algorithm.kind``) and on the command
line; the learner names come from :data:`ldectl.specs.experiment.ALGORITHM_SPECS`,
their one home, and every one of them has an entry here.

- ``ALGORITHMS``: learners (:class:`~ldectl.algos.learner.Learner` for the off-policy loop,
  :class:`~ldectl.algos.rollout.OnPolicyLearner` for the on-policy one), each an
  :class:`AlgorithmEntry` of a learner builder
  ``build(algo_spec, drone_spec, observation_spec, num_agents, device, *, seed, dt)``
  and a policy builder ``build_policy(algo_spec, drone_spec, observation_spec, device)``
  (the network an evaluation restores from a checkpoint); families that train
  several seeds in one process also give ``build_group(…, *, seeds, dt)``, a
  learner whose networks are stacked over the seeds (``ldectl train --seeds``).
- ``CONTROLLERS``: non-learning controllers (``straight``, ``apf``), each built
  by ``factory(scenario) -> policy``; the dict lives in
  :mod:`ldectl.algos.controllers` and is re-exported here so both kinds of
  name resolve from one module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from pydantic import BaseModel
from torch import nn

from ldectl.algos.coma import build_coma, build_coma_policy
from ldectl.algos.controllers import CONTROLLERS
from ldectl.algos.learner import Learner
from ldectl.algos.maddpg_family import build_maddpg_family, build_maddpg_group, build_policy
from ldectl.algos.mappo import build_gaussian_policy, build_ppo
from ldectl.algos.qmix import build_qmix, build_value_policy
from ldectl.algos.rollout import OnPolicyLearner
from ldectl.algos.roma import build_roma, build_roma_policy
from ldectl.algos.tarmac import build_tarmac, build_tarmac_policy
from ldectl.specs.experiment import ALGORITHM_NAMES
from ldectl.specs.scenario import DroneSpec, ObservationSpec


@dataclass(frozen=True)
class AlgorithmEntry:
    """How to build one learner, the policy its checkpoints restore, and which training loop collects for it."""

    build: Callable[..., Learner | OnPolicyLearner]
    build_policy: Callable[..., nn.Module]
    loop: str  # a key of ldectl.training.run.LOOPS
    build_group: Callable[..., Any] | None = None  # G seeds stacked; None: `--seeds` trains them one by one


_MADDPG_FAMILY = AlgorithmEntry(
    build=build_maddpg_family, build_policy=build_policy, loop="off-policy", build_group=build_maddpg_group
)

ALGORITHMS: dict[str, AlgorithmEntry] = {
    "lde-maddpg": _MADDPG_FAMILY,
    "gat-maddpg": _MADDPG_FAMILY,
    "maddpg": _MADDPG_FAMILY,
    "mappo": AlgorithmEntry(build=build_ppo, build_policy=build_gaussian_policy, loop="on-policy"),
    "ippo": AlgorithmEntry(build=build_ppo, build_policy=build_gaussian_policy, loop="on-policy"),
    "tarmac": AlgorithmEntry(build=build_tarmac, build_policy=build_tarmac_policy, loop="on-policy"),
    "coma": AlgorithmEntry(build=build_coma, build_policy=build_coma_policy, loop="on-policy"),
    "qmix": AlgorithmEntry(build=build_qmix, build_policy=build_value_policy, loop="value-based"),
    "vdn": AlgorithmEntry(build=build_qmix, build_policy=build_value_policy, loop="value-based"),
    "roma": AlgorithmEntry(build=build_roma, build_policy=build_roma_policy, loop="value-based"),
}
if set(ALGORITHMS) != set(ALGORITHM_NAMES):  # pragma: no cover - a learner added to one list only
    raise ImportError(f"learners {sorted(ALGORITHMS)} and algorithm specs {sorted(ALGORITHM_NAMES)} differ")

__all__ = ["ALGORITHMS", "CONTROLLERS", "AlgorithmEntry", "algorithm_entry", "build_algorithm", "build_algorithm_policy"]


def algorithm_entry(kind: str) -> AlgorithmEntry:
    """The registry entry of learner ``kind``; ValueError naming the known ones otherwise."""
    return _entry(kind)


def _entry(kind: str) -> AlgorithmEntry:
    try:
        return ALGORITHMS[kind]
    except KeyError:
        raise ValueError(f"unknown algorithm {kind!r}; known: {', '.join(ALGORITHM_NAMES)}") from None


def build_algorithm(
    algo_spec: BaseModel,
    drone_spec: DroneSpec,
    obs_spec: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float,
) -> Learner | OnPolicyLearner:
    """Build the learner named by ``algo_spec.kind``; ``dt`` is the scenario's time step."""
    kind: Any = getattr(algo_spec, "kind", None)
    return _entry(kind).build(algo_spec, drone_spec, obs_spec, num_agents, device, seed=seed, dt=dt)


def build_algorithm_policy(
    algo_spec: BaseModel, drone_spec: DroneSpec, obs_spec: ObservationSpec, device: torch.device | str = "cpu"
) -> nn.Module:
    """A fresh policy of the shape ``algo_spec`` trains, to load a checkpoint's ``policy`` state into."""
    kind: Any = getattr(algo_spec, "kind", None)
    return _entry(kind).build_policy(algo_spec, drone_spec, obs_spec, device)
