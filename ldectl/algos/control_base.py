"""What the classical controllers share: the scenario's numbers, the observation in metres, and arrival.

A controller is a policy like any trained one: a callable on a batched
``Observation`` that returns velocity commands ``(B, N, action_dims)`` in m/s.
It reads the same scaled features a network sees (what each drone senses,
noise and latency included), so it is built from the scenario whose scales
undo that scaling: :meth:`Sensed.from_observation`.

Under second-order dynamics (``drone.dynamics: double_integrator``) a command
is a velocity set-point the drone reaches at most ``a_max`` per second later;
:func:`arrive` then slows down in time to stop on the slot, and
:func:`closing_speed_limit` is the discrete-time barrier the ``cbf`` filter and
the arrival law share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ldectl.sim.types import Observation

EPS = 1e-6


@dataclass(frozen=True)
class ScenarioScales:
    """The scenario numbers a controller needs to read observations and command drones."""

    position_scale: float
    velocity_scale: float
    v_max: float
    v_min: float
    box: bool
    dt: float
    action_dims: int
    body_radius: float
    safe_distance: float
    collision_distance: float
    sense_radius: float
    second_order: bool
    braking: float
    """Deceleration the drone can always brake at, m/s² (inf under first-order dynamics)."""
    blend: float
    """λ: the fraction of the way to the command the velocity moves in one step (1 without a velocity lag)."""
    max_change: float | None
    """a_max·dt: the most the velocity changes in one step, m/s (None: no acceleration limit)."""

    @classmethod
    def from_scenario(cls, scenario) -> ScenarioScales:  # type: ignore[no-untyped-def]
        drone, dt = scenario.drone, scenario.episode.dt
        return cls(
            position_scale=scenario.observation.position_scale,
            velocity_scale=scenario.observation.velocity_scale,
            v_max=drone.v_max,
            v_min=drone.v_min,
            box=drone.action_space == "box",
            dt=dt,
            action_dims=drone.action_dims,
            body_radius=drone.body_radius,
            safe_distance=drone.safe_distance,
            collision_distance=drone.collision_distance,
            sense_radius=drone.sense_radius,
            second_order=drone.dynamics == "double_integrator",
            braking=drone.braking_deceleration(dt),
            blend=drone.step_blend(dt),
            max_change=None if drone.a_max is None or drone.dynamics == "first_order" else drone.a_max * dt,
        )


@dataclass
class Sensed:
    """What B environments × N drones sense, in metres and m/s (K neighbour and M obstacle slots).

    - ``velocity`` (B, N, 3): the drone's own velocity; ``to_slot`` (B, N, 3): slot − p_i (z zeroed in planar worlds)
    - ``neighbour_offset``, ``neighbour_velocity`` (B, N, K, 3): p_j − p_i and v_j; ``neighbour_mask`` (B, N, K)
    - ``obstacle_offset``, ``obstacle_velocity`` (B, N, M, 3): c_k − p_i and v_k; ``obstacle_radius`` (B, N, M);
      ``obstacle_mask`` (B, N, M)
    """

    velocity: torch.Tensor
    to_slot: torch.Tensor
    neighbour_offset: torch.Tensor
    neighbour_velocity: torch.Tensor
    neighbour_mask: torch.Tensor
    obstacle_offset: torch.Tensor
    obstacle_velocity: torch.Tensor
    obstacle_radius: torch.Tensor
    obstacle_mask: torch.Tensor

    @classmethod
    def from_observation(cls, obs: Observation, scales: ScenarioScales) -> Sensed:
        p, v = scales.position_scale, scales.velocity_scale
        return cls(
            velocity=obs.self_features[..., 0:3] * v,
            to_slot=to_slot(obs, scales),
            neighbour_offset=obs.neighbours[..., 0:3] * p,
            neighbour_velocity=obs.neighbours[..., 3:6] * v,
            neighbour_mask=obs.neighbour_mask,
            obstacle_offset=obs.obstacles[..., 0:3] * p,
            obstacle_velocity=obs.obstacles[..., 3:6] * v,
            obstacle_radius=obs.obstacles[..., 6] * p,
            obstacle_mask=obs.obstacle_mask,
        )


def norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis, kept as a size-1 axis."""
    return v.norm(dim=-1, keepdim=True)


def to_slot(obs: Observation, scales: ScenarioScales) -> torch.Tensor:
    """Vector from each drone to its slot in metres ``(B, N, 3)``; planar worlds ignore z."""
    offset = obs.self_features[..., 3:6] * scales.position_scale
    if scales.action_dims == 2:
        offset = torch.cat([offset[..., :2], torch.zeros_like(offset[..., 2:])], dim=-1)
    return offset


def arrive(offset: torch.Tensor, velocity: torch.Tensor, scales: ScenarioScales) -> torch.Tensor:
    """Velocity toward the slot ``offset`` away (B, N, 3): full speed, then land on it.

    First-order dynamics: min(v_max, dist/dt), which lands on the slot in one
    step. Second-order dynamics: also at most the speed from which braking at
    ``scales.braking`` still stops on the slot, √(2·a·dist) (ours).
    ``velocity`` (B, N, 3) is only read under second-order dynamics.
    """
    dist = norm(offset)
    speed = torch.minimum(dist / scales.dt, torch.full_like(dist, scales.v_max))
    if scales.second_order and math.isfinite(scales.braking):
        speed = torch.minimum(speed, torch.sqrt(2.0 * scales.braking * dist))
    return offset / dist.clamp_min(EPS) * speed


def closing_speed_limit(gap: torch.Tensor, closing: torch.Tensor, scales: ScenarioScales, decay: float,
                        deceleration: float) -> torch.Tensor:
    """The largest closing speed c⁺ (m/s, any shape) the next step may have so that a barrier keeps
    h(next) ≥ (1 − γ)·h(now), γ = ``decay``; ``gap`` is the distance left before the margin, ``closing`` the
    closing speed now (positive when approaching).

    First-order dynamics (the gap shrinks by dt·c⁺): h = gap, so c⁺ ≤ γ·gap/dt.
    Second-order dynamics (the gap shrinks by dt·(c + c⁺)/2): h = gap − max(c, 0)²/(2a), the gap left
    after braking at ``deceleration`` a, so the barrier also keeps a drone able to stop in time. With
    S = gap − dt·c/2 − (1 − γ)·h, c⁺ solves c⁺²/(2a) + dt·c⁺/2 = S:
    c⁺ = −a·dt/2 + √((a·dt/2)² + 2a·S) when S ≥ 0, and c⁺ = 2S/dt (a retreat) when S < 0.
    Braking at a keeps h constant, so a lone barrier stays feasible.
    """
    dt = scales.dt
    if not scales.second_order:
        return decay * gap / dt
    approaching = closing.clamp_min(0.0)
    if math.isfinite(deceleration):
        barrier = gap - approaching * approaching / (2.0 * deceleration)
    else:
        barrier = gap
    budget = gap - 0.5 * dt * closing - (1.0 - decay) * barrier
    retreat = 2.0 * budget / dt
    if not math.isfinite(deceleration):
        return retreat
    half = 0.5 * deceleration * dt
    forward = torch.sqrt(half * half + 2.0 * deceleration * budget.clamp_min(0.0)) - half
    return torch.where(budget >= 0, forward, retreat)


def command_space(normal: torch.Tensor, bound: torch.Tensor, velocity: torch.Tensor,
                  scales: ScenarioScales) -> torch.Tensor:
    """Turn a bound on the next velocity, n·v′ ≥ ``bound``, into one on the command, n·u ≥ result.

    Under a velocity lag v′ = (1 − λ)·v + λ·u (inside the reach ball), so n·u ≥ (bound − (1 − λ)·n·v)/λ;
    otherwise v′ = u. ``normal``, ``velocity`` (..., 3) broadcast; ``bound`` (...).
    """
    lam = scales.blend
    if lam == 1.0:
        return bound
    return (bound - (1.0 - lam) * (normal * velocity).sum(-1)) / lam


def reach_radius(scales: ScenarioScales) -> float | None:
    """Radius of the ball of commands whose velocity change one step can follow, ‖u − v‖ ≤ a_max·dt/λ, m/s
    (None without an acceleration limit)."""
    return None if scales.max_change is None else scales.max_change / scales.blend
