"""Propulsion power of a rotary-wing drone on tensors (docs/energy.md, model ``zeng2019-2kg``).

The one implementation of the formula: its constants come from the spec,
the world integrates ``power · dt`` per drone, and
:meth:`ldectl.specs.scenario.EnergySpec.power` evaluates it for one speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ldectl.specs.scenario import EnergySpec


@dataclass(frozen=True)
class PowerModel:
    """P(V) = P₀(1 + 3V²/U²) + Pᵢ·(√(1 + V⁴/4v₀⁴) − V²/2v₀²)^½ + ½d₀ρsA·V³ + W·max(v_z, 0)."""

    blade: float  # P₀, W
    tip_speed_sq: float  # U_tip², m²/s²
    induced: float  # P_i, W
    v0_sq: float  # v₀², m²/s²
    parasite: float  # ½ d₀ ρ s A, W·s³/m³
    weight: float  # W, N

    @classmethod
    def from_spec(cls, spec: EnergySpec) -> PowerModel:
        return cls(
            blade=spec.blade_profile_power,
            tip_speed_sq=spec.tip_speed**2,
            induced=spec.induced_power,
            v0_sq=spec.hover_induced_velocity**2,
            parasite=0.5 * spec.fuselage_drag_ratio * spec.air_density * spec.rotor_solidity * spec.rotor_area,
            weight=spec.weight,
        )

    def power(self, velocity: torch.Tensor) -> torch.Tensor:
        """Power in watts for velocities ``(..., 3)``: horizontal speed from x, y; climbing from z."""
        v_sq = velocity[..., 0] ** 2 + velocity[..., 1] ** 2
        return self.power_from(v_sq, velocity[..., 2])

    def power_from(self, horizontal_speed_sq: torch.Tensor, climb_rate: torch.Tensor) -> torch.Tensor:
        """Power in watts from V² and v_z (same shape)."""
        v_sq = horizontal_speed_sq
        # √(1 + x²) − x with x = V²/2v₀², written as 1/(√(1 + x²) + x) to avoid cancellation at speed
        x = v_sq * (0.5 / self.v0_sq)
        induced = torch.rsqrt(torch.sqrt(1.0 + x * x) + x) * self.induced
        blade = (1.0 + (3.0 / self.tip_speed_sq) * v_sq) * self.blade
        parasite = v_sq * torch.sqrt(v_sq) * self.parasite
        return blade + induced + parasite + climb_rate.clamp_min(0.0) * self.weight
