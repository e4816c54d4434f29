"""The discrete velocity set: the one action set every discrete-action learner flies (COMA, QMIX, VDN, ROMA).

Every reference implementation of those learners is discrete-only, so they
fly a fixed table of commanded velocities instead of the continuous speed
ball: the unit directions of the 3×3×3 lattice (26 in 3-D; the 8 of the 3×3
square with ``drone.action_dims: 2``) times each speed of ``speeds``, plus
hover. The defaults (ours) give 26 × 2 + 1 = 53 actions, the count the
reference adaptations use, with a slow speed in place of a middle one: a
drone flying axis-aligned steps of length s·dt can always end within
s·dt·√A/2 of its slot, so at 2 m/s and dt = 0.1 s it stops inside the
0.3 m arrival ball (√3/2 · 0.2 m = 0.17 m), which 5 m/s (0.43 m) cannot.
"""

from __future__ import annotations

from pydantic import Field, field_validator

from ldectl.specs.base import SpecModel


class DiscreteVelocitySpec(SpecModel):
    """Lattice directions × speeds, plus hover (ours; see the module docstring for the defaults)."""

    speeds: list[float] = Field(
        default=[2.0, 10.0],
        min_length=1,
        max_length=8,
        description=(
            "Speeds in m/s, each flown along every lattice direction; the slowest must let a drone stop inside the "
            "arrival ball (speed·dt·√dims/2 ≤ arrival_radius), the fastest at most v_max (ours)."
        ),
    )
    hover: bool = Field(default=True, description="Include the zero command (ours).")

    @field_validator("speeds")
    @classmethod
    def _positive_and_distinct(cls, speeds: list[float]) -> list[float]:
        if any(s <= 0.0 for s in speeds):
            raise ValueError(f"speeds {speeds} must all be positive (hover is its own action)")
        if len(set(speeds)) != len(speeds):
            raise ValueError(f"speeds {speeds} repeat a value; give each once")
        return sorted(speeds)
