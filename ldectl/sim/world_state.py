"""What a :class:`~ldectl.sim.world.World` lets its callers read: sizes, the step's constants and copies of its state.

Kept apart from the world's reset and step so that module holds the
simulation alone; every state accessor returns a copy, never the world's own
tensor.
"""

from __future__ import annotations

from typing import Any

import torch

from ldectl.specs.formation import FormationSpec
from ldectl.specs.scenario import FixedScenarioSpec, RandomScenarioSpec, ScenarioSpec


class WorldAccessors:
    """The read-only properties of a world (the attributes they read are set by :class:`~ldectl.sim.world.World`)."""

    formations: list[FormationSpec]
    scenarios: list[ScenarioSpec]
    scenario: ScenarioSpec
    _b: int
    _n: int
    _m: int
    _mixed: bool
    _padded: bool
    _active: torch.Tensor
    _choices: torch.Tensor
    _action_dims: int
    _device: torch.device
    _dtype: torch.dtype
    _dt: float
    _max_steps: int
    _pos: torch.Tensor
    _vel: torch.Tensor
    _slots: torch.Tensor
    _obstacles: Any
    _time: torch.Tensor
    _step: torch.Tensor
    _finished: torch.Tensor
    _metrics: Any
    _arrival_radius: float
    _seeds: torch.Tensor

    @property
    def num_envs(self) -> int:
        return self._b

    @property
    def num_agents(self) -> int:
        """N: drones per environment (in a mixed world the largest member's, padding included)."""
        return self._n

    @property
    def mixed(self) -> bool:
        """Whether the world flies several formations or scenarios (see the module docstring)."""
        return self._mixed

    @property
    def padded(self) -> bool:
        """Whether some environments have padded drones (formations of different sizes)."""
        return self._padded

    @property
    def active(self) -> torch.Tensor:
        """(B, N) bool: real drones (all True outside a padded world)."""
        return self._active.clone()

    @property
    def choices(self) -> torch.Tensor:
        """(B, 2) int64 CPU: each environment's (formation, scenario) member (zeros outside a mixed world)."""
        return self._choices.clone()

    def formation_of(self, env: int) -> FormationSpec:
        """The formation environment ``env`` is flying."""
        return self.formations[int(self._choices[env, 0])]

    @property
    def num_obstacles(self) -> int:
        """M: obstacles per environment, padding included."""
        return self._m

    @property
    def action_dims(self) -> int:
        return self._action_dims

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def max_steps(self) -> int:
        return self._max_steps

    @property
    def positions(self) -> torch.Tensor:
        """(B, N, 3) drone positions, metres (a copy, like every state accessor)."""
        return self._pos.clone(memory_format=torch.contiguous_format)

    @property
    def velocities(self) -> torch.Tensor:
        """(B, N, 3) drone velocities, m/s."""
        return self._vel.clone(memory_format=torch.contiguous_format)

    @property
    def slot_targets(self) -> torch.Tensor:
        """(B, N, 3) each drone's assigned slot, metres."""
        return self._slots.clone()

    @property
    def obstacle_positions(self) -> torch.Tensor:
        """(B, M, 3) obstacle centres (zeros for padding)."""
        return self._obstacles.position.clone()

    @property
    def obstacle_velocities(self) -> torch.Tensor:
        """(B, M, 3) obstacle velocities, m/s."""
        return self._obstacles.velocity.clone()

    @property
    def obstacle_radius(self) -> torch.Tensor:
        """(B, M) obstacle radii (0 for padding)."""
        return self._obstacles.radius.clone()

    @property
    def obstacle_mask(self) -> torch.Tensor:
        """(B, M) bool: a real obstacle, not padding."""
        return self._obstacles.mask.clone()

    @property
    def time(self) -> torch.Tensor:
        """(B,) seconds since the episode started."""
        return self._time.clone()

    @property
    def step_count(self) -> torch.Tensor:
        """(B,) int64 steps since the episode started."""
        return self._step.clone()

    @property
    def finished(self) -> torch.Tensor:
        """(B,) bool: the episode has ended and the environment awaits a reset."""
        return self._finished.clone()

    @property
    def collided(self) -> torch.Tensor:
        """(B, N) bool: drones with at least one collision this episode."""
        return self._metrics.collided().T.contiguous()

    @property
    def arrived(self) -> torch.Tensor:
        """(B, N) bool: drones that have reached their slot (within ε) at least once this episode."""
        return self._metrics.arrived.T.contiguous()

    @property
    def at_slot(self) -> torch.Tensor:
        """(B, N) bool: drones within ε of their slot now."""
        near = torch.linalg.vector_norm(self._slots - self._pos, dim=-1) < self._arrival_radius
        return near & self._active if self._padded else near

    @property
    def seeds(self) -> torch.Tensor:
        """(B,) int64 episode seed of each environment."""
        return self._seeds.clone()

    def scenario_of(self, env: int) -> FixedScenarioSpec | ScenarioSpec:
        """The scenario environment ``env`` is flying (for a random scenario: its drawn layout)."""
        scenario = self.scenarios[int(self._choices[env, 1])] if self._mixed else self.scenario
        if isinstance(scenario, RandomScenarioSpec):
            from ldectl.sim.random_scenarios import random_scenario

            n = self.formation_of(env).n_slots if self._mixed else self._n
            return random_scenario(scenario, int(self._seeds[env]), n)
        return scenario
