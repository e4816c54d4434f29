"""Classical, non-learning controllers (docs/controllers.md) and the dict that names them.

``straight`` and ``apf`` live here; ``cbf`` (:mod:`ldectl.algos.cbf`) and
``orca`` (:mod:`ldectl.algos.orca`) in their own modules. A controller is a
policy like any trained one: a callable on a batched ``Observation`` that
returns velocity commands ``(B, N, action_dims)`` in m/s, built from the
scenario whose scales undo the observation's scaling and whose
``controllers`` section holds its parameters (see ``docs/controllers.md``).
``CONTROLLERS`` maps the names used on the command line to constructors
``scenario -> controller``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ldectl.algos.cbf import CbfController
from ldectl.algos.control_base import EPS as _EPS
from ldectl.algos.control_base import ScenarioScales, arrive
from ldectl.algos.control_base import norm as _norm
from ldectl.algos.control_base import to_slot as _to_slot
from ldectl.algos.orca import OrcaController
from ldectl.sim.speed_limit import limit_speed
from ldectl.sim.types import Observation
from ldectl.specs.controllers import ApfSpec
from ldectl.specs.scenario import ScenarioSpec

__all__ = ["CONTROLLERS", "ApfController", "CbfController", "OrcaController", "ScenarioScales", "StraightController"]


class StraightController:
    """Straight to the slot at full speed, no avoidance (docs/learners.md): the floor for time and energy.

    Under second-order dynamics it brakes in time to stop on the slot (see :func:`~ldectl.algos.control_base.arrive`).
    """

    name = "straight"

    def __init__(self, scenario: ScenarioSpec) -> None:
        self.scales = ScenarioScales.from_scenario(scenario)

    def __call__(self, obs: Observation) -> torch.Tensor:
        velocity = arrive(_to_slot(obs, self.scales), obs.self_features[..., 0:3] * self.scales.velocity_scale, self.scales)
        return velocity[..., : self.scales.action_dims]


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

    The sum is clipped to v_max. Its numbers are ``controllers.apf`` of the
    scenario (:class:`~ldectl.specs.controllers.ApfSpec`); under second-order
    dynamics only the attraction brakes for the slot: the field itself has no
    notion of stopping distance, which is what the harder scenarios expose.
    """

    name = "apf"

    def __init__(self, scenario: ScenarioSpec, gains: ApfSpec | None = None) -> None:
        self.scales = ScenarioScales.from_scenario(scenario)
        self.gains = gains or scenario.controllers.apf

    def __call__(self, obs: Observation) -> torch.Tensor:
        s = self.scales
        to_slot = _to_slot(obs, s)
        velocity = arrive(to_slot, obs.self_features[..., 0:3] * s.velocity_scale, s)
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
    "cbf": CbfController,
    "orca": OrcaController,
}
"""Controller name (as on the command line) → constructor ``(scenario) -> policy``."""
