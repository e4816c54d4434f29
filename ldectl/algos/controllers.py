"""Classical, non-learning controllers: ``straight`` and ``apf`` (docs/learners.md).

A controller is a policy like any trained one: a callable on a batched
``Observation`` that returns velocity commands ``(B, N, action_dims)`` in m/s.
It reads the same scaled features a network sees, so it is built from the
scenario whose scales undo that scaling (relative positions × position_scale,
velocities × velocity_scale). ``CONTROLLERS`` maps the names used on the
command line to constructors ``scenario -> controller``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ldectl.sim.speed_limit import limit_speed
from ldectl.sim.types import Observation
from ldectl.specs.scenario import ScenarioSpec

_EPS = 1e-6


@dataclass(frozen=True)
class ScenarioScales:
    """The scenario numbers a controller needs to read observations and command drones."""

    position_scale: float
    velocity_scale: float
    v_max: float
    dt: float
    action_dims: int
    body_radius: float
    safe_distance: float
    collision_distance: float

    @classmethod
    def from_scenario(cls, scenario: ScenarioSpec) -> ScenarioScales:
        return cls(
            position_scale=scenario.observation.position_scale,
            velocity_scale=scenario.observation.velocity_scale,
            v_max=scenario.drone.v_max,
            dt=scenario.episode.dt,
            action_dims=scenario.drone.action_dims,
            body_radius=scenario.drone.body_radius,
            safe_distance=scenario.drone.safe_distance,
            collision_distance=scenario.drone.collision_distance,
        )


def _norm(v: torch.Tensor) -> torch.Tensor:
    return v.norm(dim=-1, keepdim=True)


def _arrive(to_slot: torch.Tensor, scales: ScenarioScales) -> torch.Tensor:
    """Velocity toward the slot at min(v_max, dist/dt): full speed, then land on it in one step."""
    dist = _norm(to_slot)
    speed = torch.minimum(dist / scales.dt, torch.full_like(dist, scales.v_max))
    return to_slot / dist.clamp_min(_EPS) * speed


def _to_slot(obs: Observation, scales: ScenarioScales) -> torch.Tensor:
    """Vector from each drone to its slot in metres ``(B, N, 3)``; planar worlds ignore z."""
    to_slot = obs.self_features[..., 3:6] * scales.position_scale
    if scales.action_dims == 2:
        to_slot = torch.cat([to_slot[..., :2], torch.zeros_like(to_slot[..., 2:])], dim=-1)
    return to_slot


class StraightController:
    """Straight to the slot at full speed, no avoidance (docs/learners.md): the floor for time and energy."""

    name = "straight"

    def __init__(self, scenario: ScenarioSpec) -> None:
        self.scales = ScenarioScales.from_scenario(scenario)

    def __call__(self, obs: Observation) -> torch.Tensor:
        velocity = _arrive(_to_slot(obs, self.scales), self.scales)
        return velocity[..., : self.scales.action_dims]


@dataclass(frozen=True)
class ApfGains:
    """Shape of the potential field; the defaults were tuned on s1–s9 and random scenarios."""

    obstacle_influence: float = 6.0
    """Surface distance (m) below which an obstacle repels and deflects."""
    obstacle_gain: float = 0.5
    """Repulsive speed (in units of v_max) at half the influence distance."""
    tangential_gain: float = 1.0
    """Sideways speed (in units of v_max) that steers around an obstacle in the way."""
    neighbour_gain: float = 1.0
    """Repulsive speed (in units of v_max) of a neighbour at the collision distance."""
    lookahead_s: float = 1.0
    """An approaching obstacle is treated as being where it will be this many seconds later."""


class ApfController:
    """Artificial potential field: pulled to the slot, pushed from obstacles and close neighbours.

    Per drone, in m/s:

    - attraction: the ``straight`` command toward the slot;
    - obstacles within ``obstacle_influence`` of their surface (the nearest
      sensed ones): a push along the outward normal growing as (ρ₀/δ − 1), δ the
      surface distance, plus a tangential push around the sphere when the slot
      lies behind it. The tangential part is what keeps a drone from stalling
      where attraction and repulsion cancel, in front of a sphere. An obstacle
      moving toward the drone is met where it will be ``lookahead_s`` later;
    - neighbours closer than d_safe: a push apart growing to ``neighbour_gain``·v_max
      at the collision distance.

    The sum is clipped to v_max.
    """

    name = "apf"

    def __init__(self, scenario: ScenarioSpec, gains: ApfGains | None = None) -> None:
        self.scales = ScenarioScales.from_scenario(scenario)
        self.gains = gains or ApfGains()

    def __call__(self, obs: Observation) -> torch.Tensor:
        s = self.scales
        to_slot = _to_slot(obs, s)
        velocity = _arrive(to_slot, s)
        velocity = velocity + self._obstacle_push(obs, to_slot)
        velocity = velocity + self._neighbour_push(obs)
        return limit_speed(velocity, s.v_max)[..., : s.action_dims]

    def _obstacle_push(self, obs: Observation, to_slot: torch.Tensor) -> torch.Tensor:
        s, g = self.scales, self.gains
        if obs.obstacles.shape[-2] == 0:
            return torch.zeros_like(to_slot)
        rel = obs.obstacles[..., 0:3] * s.position_scale  # (B, N, M, 3): obstacle centre − drone
        obstacle_velocity = obs.obstacles[..., 3:6] * s.velocity_scale
        radius = obs.obstacles[..., 6:7] * s.position_scale
        # meet an approaching obstacle where it is going to be (never further than it is now)
        approach = -(obstacle_velocity * rel).sum(-1, keepdim=True) / _norm(rel).clamp_min(_EPS)
        rel_ahead = rel + obstacle_velocity * g.lookahead_s * (approach > 0)
        rel = torch.where(_norm(rel_ahead) < _norm(rel), rel_ahead, rel)

        centre_distance = _norm(rel).clamp_min(_EPS)
        surface = (centre_distance - radius - s.body_radius).clamp_min(0.05)
        if s.action_dims == 2:
            # a planar drone can only step aside: push along the horizontal part of the normal
            rel = torch.cat([rel[..., :2], torch.zeros_like(rel[..., 2:])], dim=-1)
            rel = torch.where(_norm(rel) > _EPS, rel, _east_like(rel).expand_as(rel))
        outward = -rel / _norm(rel).clamp_min(_EPS)
        rho = g.obstacle_influence
        active = obs.obstacle_mask[..., None] & (surface < rho)
        strength = (rho / surface - 1.0).clamp_min(0.0)  # 1 at δ = ρ₀/2, unbounded at contact
        repulsion = outward * strength * g.obstacle_gain * s.v_max

        # tangential escape: the part of the slot direction that slides along the
        # sphere; for a slot dead behind the sphere, a fixed sideways direction
        heading = to_slot / _norm(to_slot).clamp_min(_EPS)
        heading = heading[..., None, :].expand_as(outward)
        blocked = (heading * -outward).sum(-1, keepdim=True)  # > 0: the obstacle is in the way
        tangent = heading - (heading * outward).sum(-1, keepdim=True) * outward
        fallback = torch.linalg.cross(outward, _up_like(outward).expand_as(outward), dim=-1)
        fallback_side = torch.linalg.cross(outward, _east_like(outward).expand_as(outward), dim=-1)
        fallback = torch.where(_norm(fallback) > 0.1, fallback, fallback_side)
        tangent = torch.where(_norm(tangent) > 0.05, tangent, fallback)
        tangent = tangent / _norm(tangent).clamp_min(_EPS)
        closeness = (1.0 - surface / rho).clamp(0.0, 1.0)
        sideways = tangent * (closeness * blocked.clamp_min(0.0)).sqrt() * g.tangential_gain * s.v_max

        return ((repulsion + sideways) * active).sum(dim=-2)

    def _neighbour_push(self, obs: Observation) -> torch.Tensor:
        s, g = self.scales, self.gains
        b, n = obs.batch_shape
        if obs.neighbours.shape[-2] == 0:
            return obs.self_features.new_zeros(b, n, 3)
        rel = obs.neighbours[..., 0:3] * s.position_scale  # neighbour − drone
        distance = _norm(rel).clamp_min(_EPS)
        span = max(s.safe_distance - s.collision_distance, _EPS)
        strength = ((s.safe_distance - distance) / span).clamp(0.0, 1.0)
        active = obs.neighbour_mask[..., None]
        push = -rel / distance * strength * g.neighbour_gain * s.v_max * active
        return push.sum(dim=-2)


def _up_like(v: torch.Tensor) -> torch.Tensor:
    return torch.tensor([0.0, 0.0, 1.0], dtype=v.dtype, device=v.device)


def _east_like(v: torch.Tensor) -> torch.Tensor:
    return torch.tensor([1.0, 0.0, 0.0], dtype=v.dtype, device=v.device)


ControllerFactory = Callable[..., Callable[[Observation], torch.Tensor]]

CONTROLLERS: dict[str, ControllerFactory] = {
    "straight": StraightController,
    "apf": ApfController,
}
"""Controller name (as on the command line) → constructor ``(scenario) -> policy``."""
