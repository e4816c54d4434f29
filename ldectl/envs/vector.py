"""``SwarmVectorEnv``: B swarms of one batched ``World`` as a gymnasium ``VectorEnv``.

No Python loop over environments: one ``World.step`` advances all B swarms.
Autoreset follows gymnasium 1.x's *next-step* mode: the step on which env i
finishes returns its final observation with ``terminated`` or ``truncated``
set; the following ``step`` ignores env i's action, resets it (``reset_at``) and
returns its first observation with reward 0 and both flags False.

Seeds: ``reset(seed=s)`` gives env i the episode seed ``s + i`` (the episode set
``evaluate(..., seed=s)`` plays); autoresets draw new episode seeds from the
vector env's generator.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from pydantic import BaseModel

from ldectl.envs import spaces as sw_spaces
from ldectl.envs.swarm_env import SEED_LIMIT, metrics_to_numpy, world_info
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.specs.defaults import DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.specs.resolve import resolve_pair


class SwarmVectorEnv(VectorEnv):
    """``num_envs`` independent swarms; arguments as :class:`~ldectl.envs.SwarmEnv`.

    Observations are dicts of ``(B, N, ...)`` float32 arrays, actions
    ``(B, N, action_dims)`` in m/s. ``infos`` holds the :func:`world_info` arrays
    with a leading B axis and, on the step an env finishes, ``episode_metrics``
    (per-episode values, NaN for envs that did not finish, masked by
    ``_episode_metrics``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | BaseModel = DEFAULT_SCENARIO,
        formation: str | BaseModel = DEFAULT_FORMATION,
        *,
        device: str | torch.device = "cpu",
        overrides: dict[str, Any] | None = None,
        render_mode: str | None = None,
        **fields: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported; SwarmVectorEnv has no renderer")
        if num_envs < 1:
            raise ValueError(f"num_envs {num_envs} must be at least 1")
        self.scenario, self.formation = resolve_pair(scenario, formation, {**(overrides or {}), **fields})
        self.world = World(self.scenario, self.formation, num_envs, device=resolve_device(device))
        self.num_envs = num_envs
        first = self.world.reset(torch.arange(num_envs))
        drone = self.scenario.drone
        self.single_observation_space = sw_spaces.swarm_observation_space(first)
        self.single_action_space = sw_spaces.action_space(
            drone.v_min, drone.v_max, drone.action_space, self.world.num_agents, self.world.action_dims
        )
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = torch.zeros(num_envs, dtype=torch.bool, device=self.world.device)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        super().reset(seed=seed)
        if seed is not None:
            seeds = torch.arange(seed, seed + self.num_envs)
        else:
            seeds = self._draw_seeds(self.num_envs)
        obs = self.world.reset(seeds)
        self._autoreset.zero_()
        infos = self._infos(None)
        infos["seed"] = seeds.numpy()
        return sw_spaces.to_numpy(obs), infos

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict]:
        world = self.world
        commands = torch.as_tensor(np.asarray(actions, dtype=np.float32), device=world.device)
        commands = commands.reshape(self.num_envs, world.num_agents, world.action_dims).to(world.positions.dtype)
        # Envs that finished last step are reset instead of stepped: the world steps
        # every env, so they are frozen (zero command) and reset right after.
        resetting = self._autoreset
        if resetting.any():
            commands = commands.masked_fill(resetting[:, None, None], 0.0)
        result = world.step(commands)
        done = result.done.clone()
        truncated = result.truncated.clone()
        reward = result.team_reward.clone()
        per_drone = result.reward.clone()
        finished = done & ~resetting
        infos_metrics = None
        if finished.any():
            infos_metrics = self._episode_metrics(finished)
        obs = result.obs
        if resetting.any():
            world.reset_at(resetting, self._draw_seeds(int(resetting.sum())))
            obs = world.observe()
            done[resetting] = False
            truncated[resetting] = False
            reward[resetting] = 0.0
            per_drone[resetting] = 0.0
        self._autoreset = done.clone()
        terminated = done & ~truncated
        infos = self._infos(per_drone)
        if infos_metrics is not None:
            infos["episode_metrics"], infos["_episode_metrics"] = infos_metrics
        return (
            sw_spaces.to_numpy(obs),
            reward.detach().to("cpu", torch.float64).numpy(),
            terminated.cpu().numpy(),
            truncated.cpu().numpy(),
            infos,
        )

    def _draw_seeds(self, k: int) -> torch.Tensor:
        return torch.as_tensor(self.np_random.integers(0, SEED_LIMIT, size=k), dtype=torch.int64)

    def _infos(self, rewards: torch.Tensor | None) -> dict[str, Any]:
        infos: dict[str, Any] = world_info(self.world, slice(None), rewards)
        everyone = np.ones(self.num_envs, dtype=np.bool_)
        for key in list(infos):
            infos[f"_{key}"] = everyone
        return infos

    def _episode_metrics(self, finished: torch.Tensor) -> tuple[dict[str, np.ndarray], np.ndarray]:
        mask = finished.cpu().numpy()
        values = metrics_to_numpy(self.world.finished_metrics(finished))
        batched = {}
        for key, value in values.items():
            full = np.full(self.num_envs, np.nan)
            full[mask] = value
            batched[key] = full
        return batched, mask
