"""Parameters of the classical controllers (``apf``, ``cbf``, ``orca``) and of the CBF shield.

Every number here is ours (the paper has no classical baselines); the
defaults were tuned on s1–s9 and the shipped harder scenarios. A scenario
carries them in its ``controllers`` section, so a YAML file can tune a
controller for the scenario it flies; ``docs/controllers.md`` explains
each one.
"""

from __future__ import annotations

from pydantic import Field

from ldectl.specs.base import SpecModel


class ApfSpec(SpecModel):
    """Shape of the artificial potential field."""

    obstacle_influence: float = Field(
        default=6.0, gt=0.0, description="Surface distance below which an obstacle repels and deflects, metres (ours)."
    )
    obstacle_gain: float = Field(
        default=0.5, ge=0.0, description="Repulsive speed at half the influence distance, in units of v_max (ours)."
    )
    tangential_gain: float = Field(
        default=1.0, ge=0.0, description="Sideways speed that steers around an obstacle in the way, in units of v_max (ours)."
    )
    neighbour_gain: float = Field(
        default=1.0, ge=0.0, description="Repulsive speed of a neighbour at the collision distance, in units of v_max (ours)."
    )
    lookahead_s: float = Field(
        default=1.0, ge=0.0, description="An approaching obstacle is met where it will be this many seconds later (ours)."
    )


class SolverSpec(SpecModel):
    """The batched velocity solver of ``cbf`` and ``orca``: a primal-dual interior-point method.

    Per drone it finds the command closest to a target inside the speed limit
    (and, under an acceleration limit, the velocities reachable in one step)
    and a set of half-spaces that share one slack variable: when the
    half-spaces cannot all hold, it minimises their worst violation first
    (weighted by ``slack_weight``) and the distance to the target second.
    Velocities are measured in units of v_max inside the solver.
    """

    iterations: int = Field(default=12, ge=1, le=200, description="Newton steps, a fixed number for every drone (ours).")
    centring: float = Field(
        default=0.1, gt=0.0, lt=1.0,
        description="σ: each step aims at σ times the current mean complementarity λ·g (ours).",
    )
    barrier_start: float = Field(
        default=0.1, gt=0.0, description="μ of the starting multipliers, λ = μ / g for every constraint g (ours)."
    )
    slack_weight: float = Field(
        default=100.0, gt=0.0, description="Cost of one unit (v_max) of the worst half-space violation (ours)."
    )
    boundary_fraction: float = Field(
        default=0.99, gt=0.0, lt=1.0,
        description="Each step goes at most this fraction of the way to the nearest bound of x, t or λ (ours).",
    )


class CbfSpec(SpecModel):
    """The control-barrier-function safety filter (controller ``cbf`` and the shield ``--shield cbf``)."""

    neighbour_margin: float = Field(
        default=0.2, ge=0.0, description="Kept beyond the drone collision distance from every sensed neighbour, metres (ours)."
    )
    obstacle_margin: float = Field(
        default=0.3, ge=0.0, description="Kept beyond body radius from every sensed obstacle's surface, metres (ours)."
    )
    decay: float = Field(
        default=0.2,
        gt=0.0,
        le=1.0,
        description="γ of the discrete barrier condition h(next) ≥ (1 − γ)·h(now): the share of the remaining margin a "
        "step may use up (ours).",
    )
    neighbour_responsibility: float = Field(
        default=0.5,
        gt=0.0,
        le=1.0,
        description="Share of each drone pair's bound on closing speed a drone's own approach speed may take: 0.5 "
        "reciprocal (every drone runs the filter); 1 avoids neighbours as if they never approached (ours).",
    )
    stop_within_sensing: bool = Field(
        default=True,
        description="Under an acceleration limit, also cap the speed so the drone can stop before anything it cannot "
        "see yet: an obstacle just beyond the sensing radius (ours).",
    )
    solver: SolverSpec = Field(default_factory=SolverSpec, description="The batched QP solver.")


class OrcaSpec(SpecModel):
    """Optimal reciprocal collision avoidance in 3-D (van den Berg et al. 2011, as in RVO2-3D)."""

    time_horizon: float = Field(
        default=2.0, gt=0.0, description="τ: velocities must stay collision-free with every neighbour this long, seconds (ours)."
    )
    obstacle_time_horizon: float = Field(
        default=1.0, gt=0.0, description="τ for obstacles (spheres avoided with full responsibility), seconds (ours)."
    )
    neighbour_margin: float = Field(
        default=0.2, ge=0.0, description="Added to the combined radius of two drones (the collision distance), metres (ours)."
    )
    obstacle_margin: float = Field(
        default=0.3, ge=0.0, description="Added to an obstacle's radius plus the body radius, metres (ours)."
    )
    responsibility: float = Field(
        default=0.5, gt=0.0, le=1.0,
        description="Share of the avoidance a drone takes toward a neighbour: 0.5, reciprocal, as in ORCA (van den Berg et al.)."
    )
    solver: SolverSpec = Field(default_factory=SolverSpec, description="The batched linear-program solver.")


class ControllersSpec(SpecModel):
    """Parameters of every classical controller (``straight`` has none)."""

    apf: ApfSpec = Field(default_factory=ApfSpec, description="Artificial potential field.")
    cbf: CbfSpec = Field(default_factory=CbfSpec, description="Control-barrier-function filter and shield.")
    orca: OrcaSpec = Field(default_factory=OrcaSpec, description="ORCA in 3-D.")
