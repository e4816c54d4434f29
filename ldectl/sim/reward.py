"""The per-drone reward of docs/task.md#reward (paper eq. 24–29), term by term.

r_i = w_g·r_global + w_c·r_col,i + w_o·r_obs,i + w_b·r_bnd,i + w_t·r_arr,i:

- r_global = −(1/N)·Σ_j ‖p_j − slot_j‖ / L (the same for every drone of an env);
- r_col,i = −C_c if another drone is closer than d_safe;
- r_obs,i = −C_o·Σ_{k sensed} exp(−δ²/2σ²), δ the surface distance (clamped at 0:
  inside a sphere counts as touching its surface, ours);
- r_bnd,i = −C_b if p_i lies outside Ω;
- r_arr,i = +R_t while ‖p_i − slot_i‖ < ε.

Each returned term already carries its weight; disabled terms are zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ldectl.sim.observe import Geometry
from ldectl.specs.scenario import REWARD_TERMS, DroneSpec, RewardSpec


@dataclass(frozen=True)
class RewardConfig:
    """Weighted constants of each term and which terms are on."""

    enabled: tuple[str, ...]
    global_scale: float  # w_g (divided by L per env at run time)
    collision: float  # w_c · C_c
    obstacle: float  # w_o · C_o
    boundary: float  # w_b · C_b
    arrival: float  # w_t · R_t
    safe_distance: float
    sense_radius: float
    inv_two_sigma_sq: float
    arrival_radius: float

    @classmethod
    def from_spec(cls, reward: RewardSpec, drone: DroneSpec) -> RewardConfig:
        return cls(
            enabled=reward.enabled_terms(),
            global_scale=reward.w_global,
            collision=reward.w_collision * reward.collision_penalty,
            obstacle=reward.w_obstacle * reward.obstacle_penalty,
            boundary=reward.w_boundary * reward.boundary_penalty,
            arrival=reward.w_arrival * reward.arrival_reward,
            safe_distance=drone.safe_distance,
            sense_radius=drone.sense_radius,
            inv_two_sigma_sq=1.0 / (2.0 * reward.obstacle_sigma**2),
            arrival_radius=reward.arrival_radius,
        )


def global_shares(cfg: RewardConfig, geo: Geometry, inv_length: torch.Tensor) -> torch.Tensor:
    """Each drone's own share of the global term, −w_g·‖p_i − slot_i‖/L, (N, B); r_global is their mean."""
    return geo.slot_dist * inv_length * -cfg.global_scale


def reward_terms(
    cfg: RewardConfig,
    geo: Geometry,
    inv_length: torch.Tensor,
    outside: torch.Tensor,
    at_slot: torch.Tensor,
    shares: torch.Tensor | None = None,
    inv_count: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Weighted terms keyed by the names of ``REWARD_TERMS``, each (N, B) (environment last, like ``geo``;
    ``global`` may be a (B,) row broadcast over drones).

    ``inv_length`` (B,): 1/L; ``outside`` (N, B) float 0/1: p_i ∉ Ω; ``at_slot`` (N, B) float 0/1: within ε
    of the slot; ``shares`` (N, B): :func:`global_shares`, when the caller has computed them already;
    ``inv_count`` (B,): 1 / the real drones of each env in a padded world, whose padded drones have a zero share
    (the global term is then their sum over the real drones' count, not a mean over N).
    """
    n, b = geo.slot_dist.shape
    dtype, dev = geo.slot_dist.dtype, geo.slot_dist.device
    on = cfg.enabled
    zeros = lambda: torch.zeros(n, b, device=dev, dtype=dtype)  # noqa: E731
    terms: dict[str, torch.Tensor] = {}
    if "global" in on:
        own = shares if shares is not None else global_shares(cfg, geo, inv_length)
        swarm = own.mean(0) if inv_count is None else own.sum(0) * inv_count
        terms["global"] = swarm.expand(n, b)
    if "collision" in on:
        near = geo.nearest
        if near is None:
            terms["collision"] = zeros()
        else:
            terms["collision"] = torch.lt(near, cfg.safe_distance, out=torch.empty_like(near)).mul_(-cfg.collision)
    if "obstacle" in on:
        if geo.obstacle_surface is None:
            terms["obstacle"] = zeros()
        else:
            # δ clamped to [0, r_sense]: unsensed obstacles are masked anyway, and exp of huge
            # negative arguments is slow on CPUs (denormal results)
            kernel = geo.obstacle_surface.clamp(0.0, cfg.sense_radius).square_().mul_(-cfg.inv_two_sigma_sq).exp_()
            terms["obstacle"] = kernel.mul_(geo.obstacle_sensed).sum(0).mul_(-cfg.obstacle)
    if "boundary" in on:
        terms["boundary"] = outside * -cfg.boundary
    if "arrival" in on:
        terms["arrival"] = at_slot * cfg.arrival
    return {name: terms[name] if name in terms else zeros() for name in REWARD_TERMS}
