"""``SwarmParallelEnv``: one swarm as a PettingZoo ``ParallelEnv`` (agents ``drone_0`` …).

Each agent observes its own flattened observation (``envs.spaces``: self
features, neighbours, neighbour mask, obstacles, obstacle mask) and commands its
own velocity ``(action_dims,)`` in m/s; its reward is its own drone reward. The
whole swarm ends together, so every agent leaves ``agents`` on the same step.
An agent missing from the action dict hovers (zero command).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pydantic import BaseModel

from ldectl.envs import spaces as sw_spaces
from ldectl.envs.swarm_env import SEED_LIMIT, metrics_to_numpy, world_info
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.specs.defaults import DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.specs.resolve import resolve_pair


class SwarmParallelEnv(ParallelEnv):
    """Arguments as :class:`~ldectl.envs.SwarmEnv`."""

    metadata = {"name": "ldectl_swarm_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | BaseModel = DEFAULT_SCENARIO,
        formation: str | BaseModel = DEFAULT_FORMATION,
        *,
        device: str | torch.device = "cpu",
        overrides: dict[str, Any] | None = None,
        render_mode: str | None = None,
        **fields: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported; SwarmParallelEnv has no renderer")
        self.render_mode = None
        self.scenario, self.formation = resolve_pair(scenario, formation, {**(overrides or {}), **fields})
        self.world = World(self.scenario, self.formation, 1, device=resolve_device(device))
        first = self.world.reset(torch.tensor([0]))
        n = self.world.num_agents
        self.possible_agents = [f"drone_{i}" for i in range(n)]
        self.agents: list[str] = []
        drone = self.scenario.drone
        self._observation_space = sw_spaces.flat_drone_observation_space(first)
        low = drone.v_min if drone.action_space == "box" else -drone.v_max
        self._action_space = spaces.Box(np.float32(low), np.float32(drone.v_max), (self.world.action_dims,), np.float32)
        # the global state a centralised critic may use: positions, velocities and slots of every drone
        self.state_space = spaces.Box(-np.inf, np.inf, (n * 9,), np.float32)
        self._rng = np.random.default_rng()

    @functools.cache  # noqa: B019  (PettingZoo needs the same object per agent)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            episode_seed = seed
        else:
            episode_seed = int(self._rng.integers(0, SEED_LIMIT))
        obs = self.world.reset(torch.tensor([episode_seed]))
        self.agents = list(self.possible_agents)
        return self._per_agent_obs(obs), self._per_agent_info(None)

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        world = self.world
        commands = np.zeros((1, world.num_agents, world.action_dims), dtype=np.float32)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions:
                commands[0, i] = np.asarray(actions[agent], dtype=np.float32).reshape(world.action_dims)
        result = world.step(torch.as_tensor(commands, device=world.device).to(world.positions.dtype))
        done = bool(result.done[0])
        truncated = bool(result.truncated[0])
        rewards_np = result.reward[0].detach().to("cpu", torch.float64).numpy()
        obs = self._per_agent_obs(result.obs)
        rewards = {agent: float(rewards_np[i]) for i, agent in enumerate(self.agents)}
        terminations = dict.fromkeys(self.agents, done and not truncated)
        truncations = dict.fromkeys(self.agents, truncated)
        infos = self._per_agent_info(result.reward)
        if done:
            metrics = metrics_to_numpy(world.finished_metrics(result.done))
            episode = {key: float(value[0]) for key, value in metrics.items()}
            for agent in infos:
                infos[agent]["episode_metrics"] = episode
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        w = self.world
        parts = [w.positions[0], w.velocities[0], w.slot_targets[0]]
        return torch.cat([p.reshape(-1) for p in parts]).detach().to("cpu", torch.float32).numpy()

    def close(self) -> None:
        pass

    def _per_agent_obs(self, obs: Any) -> dict[str, np.ndarray]:
        flat = sw_spaces.flatten_per_drone(obs)[0]
        return {agent: flat[i] for i, agent in enumerate(self.possible_agents) if agent in self.agents}

    def _per_agent_info(self, rewards: torch.Tensor | None) -> dict[str, dict]:
        swarm = world_info(self.world, 0, rewards)
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            if agent not in self.agents:
                continue
            infos[agent] = {
                "position": swarm["positions"][i],
                "velocity": swarm["velocities"][i],
                "slot_target": swarm["slot_targets"][i],
                "collided": bool(swarm["collided"][i]),
                "arrived": bool(swarm["arrived"][i]),
                "time": float(swarm["time"]),
            }
        return infos


def parallel_env(
    scenario: str | BaseModel = DEFAULT_SCENARIO, formation: str | BaseModel = DEFAULT_FORMATION, **kwargs: Any
) -> SwarmParallelEnv:
    """PettingZoo's conventional constructor name for :class:`SwarmParallelEnv`."""
    return SwarmParallelEnv(scenario, formation, **kwargs)
