"""Thin adapters over the batched ``World``: gymnasium, gymnasium vector and PettingZoo.

Importing this package registers the gymnasium id ``ldectl/Swarm-v0``::

    import gymnasium, ldectl.envs
    env = gymnasium.make("ldectl/Swarm-v0", scenario="s7", formation="diamond-9")
    envs = gymnasium.make_vec("ldectl/Swarm-v0", num_envs=8, vectorization_mode="vector_entry_point")
    par = ldectl.envs.parallel_env(scenario="s7", formation="diamond-9")

``make_vec`` without a mode uses the batched :class:`SwarmVectorEnv` (one world,
no Python loop over envs); ``"sync"``/``"async"`` wrap B single envs instead.
PettingZoo is imported only when :func:`parallel_env` is called.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium
from pydantic import BaseModel

from ldectl.envs.swarm_env import SwarmEnv
from ldectl.envs.vector import SwarmVectorEnv
from ldectl.sim.device import resolve_device
from ldectl.specs.defaults import DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.specs.resolve import apply_overrides, resolve_pair

if TYPE_CHECKING:
    from ldectl.envs.parallel import SwarmParallelEnv

ENV_ID = "ldectl/Swarm-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="ldectl.envs.swarm_env:SwarmEnv",
        vector_entry_point="ldectl.envs.vector:SwarmVectorEnv",
        disable_env_checker=False,
    )


def parallel_env(
    scenario: str | BaseModel = DEFAULT_SCENARIO, formation: str | BaseModel = DEFAULT_FORMATION, **kwargs: Any
) -> SwarmParallelEnv:
    """A PettingZoo ``ParallelEnv`` of one swarm (agents ``drone_0`` …); needs the ``pettingzoo`` extra."""
    try:
        from ldectl.envs.parallel import SwarmParallelEnv
    except ModuleNotFoundError as exc:
        if exc.name != "pettingzoo":
            raise
        raise ImportError("the PettingZoo adapter needs pettingzoo: pip install 'ldectl[pettingzoo]'") from None

    return SwarmParallelEnv(scenario, formation, **kwargs)


__all__ = [
    "ENV_ID",
    "SwarmEnv",
    "SwarmVectorEnv",
    "apply_overrides",
    "parallel_env",
    "resolve_device",
    "resolve_pair",
]
