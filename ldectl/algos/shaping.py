"""Potential-based progress shaping (ours, :class:`~ldectl.specs.shaping.ShapingSpec`), shared by every learner
family that offers it.

F_i = γ·(1 − terminated)·Φ_i(o′) − Φ_i(o) added to drone i's learning reward,
with Φ_i = −k·d − k_near·ρ·log(1 + d/ρ), d = ‖p_i − slot_i‖ in metres. A
potential leaves the task's optimal policies unchanged (Ng, Harada and
Russell, 1999) and puts "this step brings me closer" into the immediate reward.
"""

from __future__ import annotations

import torch

from ldectl.sim.types import SLOT_OFFSET, Observation
from ldectl.specs.shaping import ShapingSpec


def shaping_enabled(shaping: ShapingSpec) -> bool:
    return shaping.far_gain != 0.0 or shaping.near_gain != 0.0


def progress_potential(obs: Observation, shaping: ShapingSpec, position_scale: float) -> torch.Tensor:
    """Φ_i (…, N): −k·d − k_near·ρ·log(1 + d/ρ), d = ‖p_i − slot_i‖ in metres.

    Its slope is k + k_near/(1 + d/ρ): about k far from the slot, k + k_near at it.
    """
    d = torch.linalg.vector_norm(obs.self_features[..., SLOT_OFFSET], dim=-1) * position_scale
    phi = d * -shaping.far_gain
    if shaping.near_gain > 0.0:
        rho = shaping.near_radius
        phi = phi - (shaping.near_gain * rho) * torch.log1p(d / rho)
    return phi


def progress_shaping(
    obs: Observation,
    next_obs: Observation,
    terminated: torch.Tensor,
    shaping: ShapingSpec,
    *,
    gamma: float,
    position_scale: float,
) -> torch.Tensor:
    """F_i (B, N) for the step from ``obs`` to ``next_obs`` (the state reached, before any reset);
    ``terminated`` (B,): Φ of a terminal state is 0."""
    not_done = 1.0 - terminated.to(obs.self_features.dtype)
    after = progress_potential(next_obs, shaping, position_scale)
    return gamma * not_done.unsqueeze(-1) * after - progress_potential(obs, shaping, position_scale)
