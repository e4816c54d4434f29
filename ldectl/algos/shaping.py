"""The potential of the progress shaping every learner may add to its learning rewards (ours, ``ShapingSpec``)."""

from __future__ import annotations

import torch

from ldectl.sim.types import SLOT_OFFSET, Observation
from ldectl.specs.shaping import ShapingSpec


def shaping_enabled(shaping: ShapingSpec) -> bool:
    """Whether ``shaping`` changes anything (some gain is positive)."""
    return shaping.far_gain > 0.0 or shaping.near_gain > 0.0


def progress_potential(obs: Observation, shaping: ShapingSpec, position_scale: float) -> torch.Tensor:
    """Φ_i (…, N): −k·d − k_near·ρ·log(1 + d/ρ), d = ‖p_i − slot_i‖ in metres (from the observed slot offset).

    Its slope is k + k_near/(1 + d/ρ): about k far from the slot, k + k_near at it.
    """
    d = torch.linalg.vector_norm(obs.self_features[..., SLOT_OFFSET], dim=-1) * position_scale
    phi = d * -shaping.far_gain
    if shaping.near_gain > 0.0:
        rho = shaping.near_radius
        phi = phi - (shaping.near_gain * rho) * torch.log1p(d / rho)
    return phi
