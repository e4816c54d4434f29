"""Potential-based progress shaping of the learning rewards, offered to every learner (ours)."""

from __future__ import annotations

from pydantic import Field

from ldectl.specs.base import SpecModel


class ShapingSpec(SpecModel):
    """Potential-based progress shaping of the learning rewards (ours; Ng, Harada and Russell, ICML 1999).

    The critics learn from r_i + γ·Φ_i(s′) − Φ_i(s) with
    Φ_i = −k·d − k_near·ρ·log(1 + d/ρ), d = ‖p_i − slot_i‖: a potential leaves
    the optimal policies of the task unchanged, while the immediate reward now
    says which step brings a drone closer, instead of leaving that to the
    bootstrapped value. The environment reward, the metrics and every reported
    reward are SPEC §7's, unshaped.
    """

    far_gain: float = Field(
        default=0.08,
        ge=0.0,
        description=(
            "k, per metre: the slope of Φ far from the slot; 0.08 ≈ w_g/(L·(1 − γ)) at the default scenario, so the "
            "shaped value of hovering far away is nearly flat (ours)."
        ),
    )
    near_gain: float = Field(
        default=1.0, ge=0.0, description="k_near, per metre: the extra slope of Φ at the slot, where arrival is decided (ours)."
    )
    near_radius: float = Field(default=1.0, gt=0.0, description="ρ, metres: the extra slope halves at this distance (ours).")
