"""``SwarmEnv``: one swarm (B = 1) of the batched ``World`` as a ``gymnasium.Env``.

The action is every drone's velocity command ``(N, action_dims)`` in m/s, the
observation a ``Dict`` of the ``Observation`` arrays (see ``envs.spaces``), the
reward the team reward (the mean of the drones' rewards). Per-drone rewards and
the world state a plot or a scripted policy needs travel in ``info``.

Seeding follows gymnasium: ``reset(seed=s)`` plays the episode the world draws
for seed ``s`` (the same episode ``evaluate(..., seed=s)`` plays in its env 0),
and later resets without a seed draw episode seeds from the env's generator.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel

from ldectl.envs import spaces as sw_spaces
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.specs.defaults import DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.specs.resolve import resolve_pair

SEED_LIMIT = 2**31 - 1


def world_info(world: World, index: slice | np.ndarray | int, rewards: torch.Tensor | None) -> dict[str, np.ndarray]:
    """The per-step ``info`` arrays of the envs picked by ``index`` (numpy, float32 / bool).

    Keys: ``positions``, ``velocities``, ``slot_targets`` (.., N, 3),
    ``obstacle_positions`` (.., M, 3), ``obstacle_radius`` and ``obstacle_mask``
    (.., M), ``time`` in seconds, per-drone ``rewards`` (.., N), ``collided`` and
    ``arrived`` (.., N) bool.
    """

    def arr(t: torch.Tensor, dtype: type = np.float32) -> np.ndarray:
        return np.array(t[index].detach().to("cpu").numpy(), dtype=dtype)  # a copy: callers keep infos

    reward_t = rewards if rewards is not None else torch.zeros(world.num_envs, world.num_agents, device=world.device)
    return {
        "positions": arr(world.positions),
        "velocities": arr(world.velocities),
        "slot_targets": arr(world.slot_targets),
        "obstacle_positions": arr(world.obstacle_positions),
        "obstacle_radius": arr(world.obstacle_radius),
        "obstacle_mask": arr(world.obstacle_mask, np.bool_),
        "time": arr(world.time, np.float64),
        "rewards": arr(reward_t),
        "collided": arr(world.collided, np.bool_),
        "arrived": arr(world.arrived, np.bool_),
    }


def metrics_to_numpy(metrics: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    """``finished_metrics`` output as float64 arrays ``(k,)``."""
    return {key: value.detach().to("cpu", torch.float64).numpy() for key, value in metrics.items()}


class SwarmEnv(gym.Env):
    """A single swarm flying one scenario in one formation.

    Args:
        scenario: shipped name, YAML path or a scenario model (default: the default experiment's).
        formation: shipped name, YAML path or a formation model (default: the default experiment's).
        device: torch device of the world (``"cpu"``, ``"cuda"`` or ``"auto"``).
        overrides: scenario fields to change; dotted keys reach nested fields.
        **fields: more scenario overrides given as keywords (``goal=(50, 50, 100)``).
    """

    metadata = {"render_modes": []}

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
            raise ValueError(f"render_mode {render_mode!r} is not supported; SwarmEnv has no renderer")
        self.scenario, self.formation = resolve_pair(scenario, formation, {**(overrides or {}), **fields})
        self.world = World(self.scenario, self.formation, 1, device=resolve_device(device))
        spec = self.scenario
        first = self.world.reset(torch.tensor([0]))
        self.observation_space = sw_spaces.swarm_observation_space(first)
        self.action_space = sw_spaces.action_space(
            spec.drone.v_min, spec.drone.v_max, spec.drone.action_space, self.world.num_agents, self.world.action_dims
        )
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(0, SEED_LIMIT))
        obs = self.world.reset(torch.tensor([episode_seed]))
        self._done = False
        info = world_info(self.world, 0, None)
        info["seed"] = episode_seed
        return self._observation(obs), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        commands = torch.as_tensor(np.asarray(action, dtype=np.float32), device=self.world.device)
        commands = commands.reshape(1, self.world.num_agents, self.world.action_dims).to(self.world.positions.dtype)
        result = self.world.step(commands)
        done = bool(result.done[0])
        truncated = bool(result.truncated[0])
        terminated = done and not truncated
        info = world_info(self.world, 0, result.reward)
        if done:
            self._done = True
            finished = metrics_to_numpy(self.world.finished_metrics(result.done))
            info["episode_metrics"] = {key: float(value[0]) for key, value in finished.items()}
        return self._observation(result.obs), float(result.team_reward[0]), terminated, truncated, info

    @staticmethod
    def _observation(obs: Any) -> dict[str, np.ndarray]:
        return {key: value[0] for key, value in sw_spaces.to_numpy(obs).items()}
