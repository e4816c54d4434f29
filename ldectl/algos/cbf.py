"""The control-barrier-function safety filter: controller ``cbf`` and the shield ``--shield cbf``.

Per drone, from what it senses alone (decentralised), the filter returns the
command closest to a nominal one (``straight``'s for the controller, any
policy's for the shield) such that, after one step, every barrier

- neighbour j: h = ‖p_i − p_j‖ − (collision distance + ``neighbour_margin``),
- obstacle k: h = ‖p_i − c_k‖ − (r_k + body radius + ``obstacle_margin``),

obeys the discrete-time condition h(next) ≥ (1 − γ)·h(now), γ = ``decay``,
with moving obstacles' velocities included, inside the speed limit (and,
under an acceleration limit, the commands one step can follow). Each barrier
is linearised along its normal n (the distance is convex, so the linear
bound is conservative) into a bound on the closing speed,
c⁺ ≤ :func:`~ldectl.algos.control_base.closing_speed_limit`, which under
second-order dynamics is the higher-order barrier h = gap − c²/(2a) that
keeps every drone able to brake in time. Obstacles get the whole bound:

    n·v′ ≥ n·v_k − c_max.

A pair of drones splits theirs: drone i takes the share ρ =
``neighbour_responsibility`` of the pair's bound on its own approach speed,
split around hovering as in the decentralised barrier certificates of Wang,
Ames and Egerstedt (2017):

    n·u_i ≥ −ρ·c_max   (under second-order dynamics: n·v′_i, with c_max of deceleration a/ρ),

so with ρ = ½ and both drones filtered the two halves add up to the pair's
barrier whatever either drone does. Under first-order dynamics hovering
meets every barrier of a drone that is outside its margins, so the filter is
always feasible; under second-order dynamics braking lowers the approach
speed toward every neighbour at once, which keeps crowds feasible far more
often than a split around the pair's current velocities does (ours: that
split let most of a 25-drone swap collide under a_max = 5 m/s²).

The QP (all drones of all environments at once) is solved by
:func:`~ldectl.algos.velocity_qp.solve_velocities`, a primal-dual
interior-point method with a fixed number of Newton steps
(``controllers.cbf.solver``); when the barriers cannot all hold it minimises
the worst violation, then the distance to the nominal command.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch

from ldectl.algos.control_base import (
    EPS,
    ScenarioScales,
    Sensed,
    arrive,
    closing_speed_limit,
    command_space,
    reach_radius,
    to_slot,
)
from ldectl.algos.velocity_qp import Ball, HalfSpaces, solve_velocities
from ldectl.sim.types import Observation
from ldectl.specs.controllers import CbfSpec


class CbfFilter:
    """The safety filter of one scenario: ``filter(obs, nominal (B, N, D)) -> (B, N, D)`` m/s."""

    def __init__(self, scenario, spec: CbfSpec | None = None) -> None:  # type: ignore[no-untyped-def]
        self.scales = ScenarioScales.from_scenario(scenario)
        self.spec = spec or scenario.controllers.cbf
        self.last_violation: torch.Tensor | None = None
        """(B, N) m/s: how far the last call had to relax the barriers (0 where they all held)."""

    def constraints(self, sensed: Sensed) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Barrier half-spaces n·u ≥ b on each drone's command: normals (B, N, C, 3), bounds (B, N, C), masks
        (B, N, C) bool, neighbours first (C = K + M)."""
        s, spec = self.scales, self.spec
        v = sensed.velocity[..., None, :]  # (B, N, 1, 3)
        rho, gamma = spec.neighbour_responsibility, spec.decay

        # neighbours: n from the neighbour to the drone
        rel = sensed.neighbour_offset
        dist = rel.norm(dim=-1)
        n_nb = -rel / dist.clamp_min(EPS)[..., None]
        gap = dist - (s.collision_distance + spec.neighbour_margin)
        closing = (n_nb * (sensed.neighbour_velocity - v)).sum(-1)
        limit = closing_speed_limit(gap, closing, s, gamma, s.braking / rho)
        b_nb = -rho * limit  # the drone's own approach speed takes its share of the pair's bound

        # obstacles: n from the centre to the drone
        rel = sensed.obstacle_offset
        dist = rel.norm(dim=-1)
        n_ob = -rel / dist.clamp_min(EPS)[..., None]
        gap = dist - sensed.obstacle_radius - (s.body_radius + spec.obstacle_margin)
        closing = (n_ob * (sensed.obstacle_velocity - v)).sum(-1)
        limit = closing_speed_limit(gap, closing, s, gamma, s.braking)
        b_ob = (n_ob * sensed.obstacle_velocity).sum(-1) - limit

        normal = torch.cat([n_nb, n_ob], dim=-2)
        bound = command_space(normal, torch.cat([b_nb, b_ob], dim=-1), v, s)
        return normal, bound, torch.cat([sensed.neighbour_mask, sensed.obstacle_mask], dim=-1)

    def speed_cap(self, sensed: Sensed) -> torch.Tensor | None:
        """(B, N) m/s: the speed from which a drone still stops before an obstacle just beyond its sensing
        radius, straight ahead (None under first-order dynamics, or when ``stop_within_sensing`` is off)."""
        s = self.scales
        if not (self.spec.stop_within_sensing and s.second_order and math.isfinite(s.braking)):
            return None
        gap = torch.full_like(sensed.velocity[..., 0], s.sense_radius - s.body_radius - self.spec.obstacle_margin)
        return closing_speed_limit(gap, sensed.velocity.norm(dim=-1), s, 1.0, s.braking).clamp_min(0.0)

    def __call__(self, obs: Observation, nominal: torch.Tensor) -> torch.Tensor:
        s = self.scales
        sensed = Sensed.from_observation(obs, s)
        normal, bound, mask = self.constraints(sensed)
        command, violation = solve_commands(nominal, sensed.velocity, normal, bound, mask, s, self.spec.solver,
                                            speed_cap=self.speed_cap(sensed))
        self.last_violation = violation
        return command


def solve_commands(nominal: torch.Tensor, velocity: torch.Tensor, normal: torch.Tensor, bound: torch.Tensor,
                   mask: torch.Tensor, scales: ScenarioScales, solver: Any,
                   speed_cap: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The commands (B, N, D) closest to ``nominal`` (B, N, D) inside the half-spaces ``normal`` (B, N, C, 3) ·
    u ≥ ``bound`` (B, N, C) where ``mask`` (B, N, C), the speed limit (lowered to ``speed_cap`` (B, N) where
    given; not in the ``box`` action space) and the reach of ``velocity`` (B, N, 3); also the worst violation
    left (B, N). Planar worlds use the normals' x, y parts (v_z stays 0)."""
    b, n, d = nominal.shape
    count = normal.shape[-2]
    normal = torch.where(mask[..., None], normal, 0.0)  # padding may hold anything, even NaN
    bound = torch.where(mask, bound, 0.0)
    planes = normal[..., :d].permute(3, 2, 0, 1).reshape(d, count, b * n)
    offsets = bound.permute(2, 0, 1).reshape(count, b * n)
    flags = mask.permute(2, 0, 1).reshape(count, b * n).to(nominal.dtype)
    target = nominal.permute(2, 0, 1).reshape(d, b * n)
    radius = reach_radius(scales)
    reach = None
    if radius is not None:
        centre = velocity[..., :d].permute(2, 0, 1).reshape(d, b * n)
        reach = Ball(centre, torch.full((b * n,), radius, dtype=nominal.dtype, device=nominal.device))
    box = (scales.v_min, scales.v_max) if scales.box else None
    cap = None if speed_cap is None else speed_cap.reshape(b * n).clamp_max(scales.v_max)
    solution = solve_velocities(target, HalfSpaces(planes, offsets, flags), solver, v_max=scales.v_max, box=box,
                                reach=reach, speed_limit=cap)
    command = solution.command.reshape(d, b, n).permute(1, 2, 0).contiguous()
    return command, solution.violation.reshape(b, n)


class CbfController:
    """``cbf``: the safety filter over ``straight`` (full speed to the slot, braking for it under an
    acceleration limit)."""

    name = "cbf"

    def __init__(self, scenario) -> None:  # type: ignore[no-untyped-def]
        self.filter = CbfFilter(scenario)
        self.scales = self.filter.scales

    def __call__(self, obs: Observation) -> torch.Tensor:
        s = self.scales
        velocity = obs.self_features[..., 0:3] * s.velocity_scale
        nominal = arrive(to_slot(obs, s), velocity, s)
        return self.filter(obs, nominal[..., : s.action_dims])


class CbfShield:
    """A policy flown through the CBF filter: its commands are the filter's nominal ones."""

    def __init__(self, policy: Callable[[Observation], torch.Tensor], scenario, name: str | None = None) -> None:  # type: ignore[no-untyped-def]
        self.policy = policy
        self.filter = CbfFilter(scenario)
        inner = getattr(policy, "name", None) or type(policy).__name__
        self.name = name or f"{inner}+cbf"

    def attach(self, world: Any) -> None:
        attach = getattr(self.policy, "attach", None)
        if callable(attach):
            attach(world)

    @torch.no_grad()
    def __call__(self, obs: Observation) -> torch.Tensor:
        nominal = torch.as_tensor(self.policy(obs)).to(obs.self_features.dtype)
        return self.filter(obs, nominal)


SHIELDS: dict[str, Callable[..., CbfShield]] = {"cbf": CbfShield}
"""Shield name (as in ``--shield`` and ``RUN+cbf``) → constructor ``(policy, scenario) -> shielded policy``."""
