"""Obstacle specs: spheres and the five motion models that move them.

Harmonic and circular motion are closed-form functions of time; linear motion
reflects at the airspace walls; a random walk keeps its speed in the horizontal
plane and redraws its heading each step with a given probability.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, field_validator

from ldectl.specs.base import SpecModel, Vec3


class StaticMotion(SpecModel):
    """The obstacle stays at its position."""

    kind: Literal["static"] = "static"

    def peak_speed(self) -> float:
        return 0.0


class LinearMotion(SpecModel):
    """Constant velocity, reflecting off the airspace walls (ours)."""

    kind: Literal["linear"]
    velocity: Vec3 = Field(description="Velocity [vx, vy, vz] in m/s.")

    def peak_speed(self) -> float:
        return math.sqrt(sum(v * v for v in self.velocity))


class HarmonicMotion(SpecModel):
    """p(t) = p0 + amplitude · sin(omega · t + phase) · axis (axis normalised)."""

    kind: Literal["harmonic"]
    amplitude: float = Field(ge=0.0, description="Amplitude A in metres.")
    omega: float = Field(description="Angular frequency ω in rad/s.")
    phase: float = Field(default=0.0, description="Phase φ in radians.")
    axis: Vec3 = Field(default=(0.0, 0.0, 1.0), description="Direction of oscillation (normalised).")

    @field_validator("axis")
    @classmethod
    def _nonzero_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if math.sqrt(sum(c * c for c in v)) < 1e-9:
            raise ValueError("axis has zero length; give a direction such as [0, 0, 1]")
        return v

    def peak_speed(self) -> float:
        return abs(self.amplitude * self.omega)


class CircularMotion(SpecModel):
    """Motion on a circle around the obstacle's ``position``:
    p(t) = position + radius · (cos(ωt + φ) · u + sin(ωt + φ) · v), (u, v) spanning ``plane``."""

    kind: Literal["circular"]
    radius: float = Field(gt=0.0, description="Circle radius in metres.")
    omega: float = Field(description="Angular speed ω in rad/s (sign gives the direction).")
    phase: float = Field(default=0.0, description="Starting angle φ in radians.")
    plane: Literal["xy", "xz", "yz"] = Field(default="xy", description="Plane of the circle.")

    def peak_speed(self) -> float:
        return abs(self.radius * self.omega)


class RandomWalkMotion(SpecModel):
    """Constant speed in the horizontal plane; each step, with probability
    ``turn_probability``, a new heading is drawn uniformly (seeded per environment)."""

    kind: Literal["random_walk"]
    speed: float = Field(ge=0.0, description="Speed in m/s.")
    turn_probability: float = Field(ge=0.0, le=1.0, description="Chance per step of a new heading.")

    def peak_speed(self) -> float:
        return self.speed


MotionSpec = Annotated[
    StaticMotion | LinearMotion | HarmonicMotion | CircularMotion | RandomWalkMotion,
    Field(discriminator="kind"),
]
MOTION_KINDS = ("static", "linear", "harmonic", "circular", "random_walk")


class ObstacleSpec(SpecModel):
    """A spherical obstacle and how it moves."""

    position: Vec3 = Field(description="Centre at t = 0 (for circular motion: the circle's centre), metres.")
    radius: float = Field(default=5.0, gt=0.0, description="Sphere radius in metres (paper: 5 m).")
    motion: MotionSpec = Field(default_factory=StaticMotion, description="Motion model; static by default.")

    def peak_speed(self) -> float:
        """Largest speed the motion model reaches, m/s."""
        return self.motion.peak_speed()
