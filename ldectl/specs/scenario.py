"""Scenario specs: the airspace, the drones, the obstacles, the reward and the rules.

Two kinds share every world field: ``fixed`` scenarios list their obstacles
(the paper's s1–s8 and our s9); ``random`` scenarios draw 1–4 moving obstacles
in the corridor between spawn and goal from a seed (docs/task.md#scenarios).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, TypeAdapter, model_validator

from ldectl.specs.base import FieldError, SpecModel, Vec3, VersionedSpec
from ldectl.specs.controllers import ControllersSpec
from ldectl.specs.limits import MAX_EPISODE_STEPS, MAX_SPEED, MIN_DT
from ldectl.specs.obstacles import MOTION_KINDS, ObstacleSpec

REWARD_TERMS = ("global", "collision", "obstacle", "boundary", "arrival")
# Paper table 5: which terms each ablation preset keeps.
REWARD_PRESETS: dict[str, tuple[str, ...]] = {
    "A": ("global", "obstacle", "boundary", "arrival", "collision"),
    "B": ("global", "boundary", "arrival", "collision"),
    "C": ("global", "arrival", "collision"),
    "D": ("global", "collision"),
    "E": ("global",),
}


class AirspaceSpec(SpecModel):
    """The box Ω the swarm must stay in."""

    low: Vec3 = Field(default=(0.0, 0.0, 0.0), description="Lower corner of Ω in metres (paper).")
    high: Vec3 = Field(default=(150.0, 150.0, 150.0), description="Upper corner of Ω in metres (paper).")

    @model_validator(mode="after")
    def _ordered(self) -> AirspaceSpec:
        if any(h <= lo for lo, h in zip(self.low, self.high, strict=False)):
            raise FieldError("high", f"high {list(self.high)} must exceed low {list(self.low)} on every axis")
        return self

    def contains(self, p: np.ndarray) -> np.ndarray:
        """Whether points ``(..., 3)`` lie inside Ω."""
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        return np.all((p >= lo) & (p <= hi), axis=-1)


class DroneSpec(SpecModel):
    """Drone body, speed limit, sensing and action space."""

    v_max: float = Field(default=10.0, gt=0.0, le=MAX_SPEED, description="Speed limit in m/s (paper).")
    v_min: float = Field(default=0.0, ge=0.0, description="Lower bound of each axis in the `box` action space (paper; 0 allows hovering).")
    body_radius: float = Field(default=0.25, gt=0.0, description="Body radius r_d in metres (paper).")
    collision_distance: float = Field(default=0.5, gt=0.0, description="Two drones closer than this collide, metres (paper).")
    safe_distance: float = Field(default=2.0, gt=0.0, description="d_safe of the collision penalty, metres (paper eq. 26).")
    sense_radius: float = Field(default=10.0, gt=0.0, description="Sensing radius r_sense in metres (paper).")
    action_space: Literal["ball", "box"] = Field(
        default="ball",
        description="`ball`: clip the velocity norm to v_max (ours); `box`: clip each axis to [v_min, v_max] (paper eq. 19).",
    )
    action_dims: Literal[2, 3] = Field(
        default=3, description="3: full 3-D velocity; 2: planar, each drone held at its slot altitude (ours)."
    )
    dynamics: Literal["first_order", "double_integrator"] = Field(
        default="first_order",
        description=(
            "`first_order`: the velocity becomes the (limited) command at once, p ← p + dt·v (paper); "
            "`double_integrator`: the drone accelerates toward the command, at most `a_max`, with the velocity lag "
            "`velocity_lag`, and p ← p + dt·(v + v′)/2, exact for the step's constant acceleration (ours)."
        ),
    )
    a_max: float | None = Field(
        default=None,
        gt=0.0,
        description="Acceleration limit of `double_integrator` dynamics, m/s²; null: none (ours).",
    )
    velocity_lag: float = Field(
        default=0.0,
        ge=0.0,
        description=(
            "Time constant τ of `double_integrator` dynamics, seconds: each step the velocity moves dt/max(τ, dt) of the "
            "way to the command (before `a_max`); 0 moves it all the way (ours)."
        ),
    )
    command_latency_steps: int = Field(
        default=0,
        ge=0,
        le=100,
        description="Actuation latency: a command takes effect this many steps after it is given; until then the drone "
        "flies the earlier ones (zero after a reset) (ours).",
    )

    @model_validator(mode="after")
    def _consistent(self) -> DroneSpec:
        if self.v_min > self.v_max:
            raise FieldError("v_min", f"v_min {self.v_min} exceeds v_max {self.v_max}")
        if self.dynamics == "first_order":
            if self.a_max is not None:
                raise FieldError("a_max", "an acceleration limit needs `dynamics: double_integrator`; set it or drop a_max")
            if self.velocity_lag > 0.0:
                raise FieldError(
                    "velocity_lag", "a velocity lag needs `dynamics: double_integrator`; set it or drop velocity_lag"
                )
        return self

    @property
    def velocity_is_state(self) -> bool:
        """Whether a drone's own velocity tells it more than its last command: under second-order dynamics or a
        command latency it is state a policy needs to see."""
        return self.dynamics != "first_order" or self.command_latency_steps > 0

    def step_blend(self, dt: float) -> float:
        """λ = dt / max(τ, dt): the fraction of the way to the command the velocity moves in one step."""
        return dt / max(self.velocity_lag, dt)

    def braking_deceleration(self, dt: float) -> float:
        """Deceleration a drone can always brake at, m/s² (inf under first-order dynamics or without `a_max`):
        min(a_max, λ·v_max/dt), commanding full speed backwards through the velocity lag."""
        if self.dynamics == "first_order":
            return math.inf
        lag_limit = self.step_blend(dt) * self.v_max / dt if self.velocity_lag > dt else math.inf
        return min(self.a_max if self.a_max is not None else math.inf, lag_limit)


class ObservationSpec(SpecModel):
    """How much each drone sees and how features are scaled before the network."""

    max_neighbours: int = Field(default=8, ge=0, le=64, description="K_max: nearest neighbours observed (ours).")
    max_obstacles: int = Field(default=4, ge=0, le=64, description="M_max: nearest obstacles observed (ours).")
    position_scale: float = Field(default=10.0, gt=0.0, description="Relative positions are divided by this (r_sense, ours).")
    velocity_scale: float = Field(default=10.0, gt=0.0, description="Velocities are divided by this (v_max, ours).")
    position_noise: float = Field(
        default=0.0,
        ge=0.0,
        description=(
            "Std of Gaussian sensing noise on positions, metres: one error per drone on its own position (shifting its "
            "slot, goal and airspace features together) and one per sensed neighbour or obstacle on its relative "
            "position; drawn afresh each step from the episode seed (ours)."
        ),
    )
    velocity_noise: float = Field(
        default=0.0,
        ge=0.0,
        description="Std of Gaussian sensing noise on the own, neighbour and obstacle velocities, m/s (ours).",
    )
    latency_steps: int = Field(
        default=0,
        ge=0,
        le=100,
        description="Sensing latency: each observation shows the world this many steps ago (the spawn state until "
        "then) (ours).",
    )


class SpawnSpec(SpecModel):
    """Where the swarm starts: a compact grid next to the start point, at rest (ours)."""

    origin: Vec3 = Field(default=(0.0, 0.0, 0.0), description="Start point, metres.")
    margin: float = Field(
        default=1.0, ge=0.0, description="Offset of the grid's first corner from the start point along x and y, metres (ours)."
    )
    altitude: float = Field(default=1.0, description="Height of the grid above the start point, metres (ours).")
    spacing: float = Field(default=3.0, gt=0.0, description="Grid spacing, metres (ours).")
    jitter: float = Field(
        default=0.5, ge=0.0, description="Seeded uniform jitter per axis (x, y), at most this many metres (ours)."
    )
    layout: Literal["grid", "formation"] = Field(
        default="grid",
        description=(
            "`grid`: the compact grid next to the start point (ours); `formation`: drone i starts on slot i of the "
            "formation around the goal (then `origin`, `margin`, `altitude` and `spacing` are unused; fixed scenarios only)."
        ),
    )

    def grid(self, n: int) -> np.ndarray:
        """Spawn positions ``(n, 3)`` before jitter."""
        cols = max(1, math.ceil(math.sqrt(n)))
        k = np.arange(n)
        x = self.margin + (k % cols) * self.spacing
        y = self.margin + (k // cols) * self.spacing
        z = np.full(n, self.altitude)
        return np.asarray(self.origin) + np.stack([x, y, z], axis=1)


class RewardSpec(SpecModel):
    """Hierarchical reward (paper eq. 24–29); the constants the paper leaves open are ours."""

    preset: Literal["A", "B", "C", "D", "E"] | None = Field(
        default="A", description="Ablation preset of paper table 5; `terms` overrides it."
    )
    terms: list[Literal["global", "collision", "obstacle", "boundary", "arrival"]] | None = Field(
        default=None, description="Explicit set of enabled terms (instead of a preset)."
    )
    w_global: float = Field(default=0.6, description="Weight of the global formation term (paper).")
    w_collision: float = Field(default=0.8, description="Weight of the drone-drone collision term (paper).")
    w_obstacle: float = Field(default=0.7, description="Weight of the obstacle term (paper).")
    w_boundary: float = Field(default=0.3, description="Weight of the boundary term (paper).")
    w_arrival: float = Field(default=1.0, description="Weight of the arrival term (paper).")
    collision_penalty: float = Field(default=2.0, ge=0.0, description="C_c: penalty while another drone is within d_safe (ours).")
    obstacle_penalty: float = Field(default=2.0, ge=0.0, description="C_o: scale of the Gaussian obstacle penalty (ours).")
    boundary_penalty: float = Field(default=2.0, ge=0.0, description="C_b: penalty while outside Ω (ours).")
    arrival_reward: float = Field(default=1.0, ge=0.0, description="R_t: reward while within ε of the slot (ours).")
    obstacle_sigma: float = Field(
        default=2.0,
        gt=0.0,
        description="σ of the obstacle penalty over surface distance, metres (ours; the paper's 0.8 m trigger distance is allowed).",
    )
    arrival_radius: float = Field(default=0.3, gt=0.0, description="ε: a drone within this distance of its slot has arrived, metres (paper).")
    length_scale: float | None = Field(
        default=None, gt=0.0, description="L of the global term, metres; default: the initial mean distance to the slots (ours)."
    )

    @model_validator(mode="after")
    def _preset_or_terms(self) -> RewardSpec:
        if self.terms is not None and self.preset not in (None, "A"):
            raise FieldError("terms", "give either `preset` or `terms`, not both")
        if self.terms is not None and len(set(self.terms)) != len(self.terms):
            raise FieldError("terms", f"terms {self.terms} repeat an entry")
        return self

    def enabled_terms(self) -> tuple[str, ...]:
        """The reward terms this spec switches on, in REWARD_TERMS order."""
        chosen = set(self.terms) if self.terms is not None else set(REWARD_PRESETS[self.preset or "A"])
        return tuple(t for t in REWARD_TERMS if t in chosen)


class EnergySpec(SpecModel):
    """Rotary-wing propulsion power model (Zeng, Xu and Zhang 2019) with a 2 kg drone's parameters."""

    model: Literal["zeng2019-2kg"] = Field(default="zeng2019-2kg", description="Name of the energy model; results always name it.")
    profile_drag: float = Field(default=0.012, gt=0.0, description="δ, blade profile drag coefficient.")
    air_density: float = Field(default=1.225, gt=0.0, description="ρ, kg/m³.")
    rotor_solidity: float = Field(default=0.05, gt=0.0, description="s.")
    rotor_area: float = Field(default=0.503, gt=0.0, description="A, m².")
    blade_angular_velocity: float = Field(default=300.0, gt=0.0, description="Ω, rad/s.")
    rotor_radius: float = Field(default=0.4, gt=0.0, description="R, m.")
    induced_correction: float = Field(default=0.1, ge=0.0, description="k, incremental induced power correction.")
    weight: float = Field(default=20.0, gt=0.0, description="W, N.")
    fuselage_drag_ratio: float = Field(default=0.6, ge=0.0, description="d₀.")

    @property
    def tip_speed(self) -> float:
        """U_tip = Ω·R, m/s."""
        return self.blade_angular_velocity * self.rotor_radius

    @property
    def blade_profile_power(self) -> float:
        """P₀ = δ/8 · ρ s A Ω³ R³, W."""
        return self.profile_drag / 8.0 * self.air_density * self.rotor_solidity * self.rotor_area * self.tip_speed**3

    @property
    def induced_power(self) -> float:
        """P_i = (1 + k) W^1.5 / √(2ρA), W."""
        return (1.0 + self.induced_correction) * self.weight**1.5 / math.sqrt(2.0 * self.air_density * self.rotor_area)

    @property
    def hover_induced_velocity(self) -> float:
        """v₀ = √(W / 2ρA), m/s."""
        return math.sqrt(self.weight / (2.0 * self.air_density * self.rotor_area))

    def power(self, horizontal_speed: float, climb_rate: float = 0.0) -> float:
        """P(V) in watts plus W·max(v_z, 0) for climbing, for one speed.

        The formula lives once, in :class:`ldectl.sim.energy.PowerModel` (the
        world's tensors); this evaluates it in float64.
        """
        import torch

        from ldectl.sim.energy import PowerModel

        v = torch.tensor(horizontal_speed, dtype=torch.float64)
        return float(PowerModel.from_spec(self).power_from(v * v, torch.tensor(climb_rate, dtype=torch.float64)))


class EpisodeSpec(SpecModel):
    """Time step and episode end."""

    dt: float = Field(default=0.1, ge=MIN_DT, description="Time step in seconds (paper).")
    t_max: float = Field(
        default=40.0, gt=0.0,
        description=f"Episode limit in seconds (paper: 40 s = 400 steps); t_max / dt is at most {MAX_EPISODE_STEPS} steps.",
    )
    hold_time: float = Field(default=1.0, ge=0.0, description="The episode ends early once every drone has held its slot this long, seconds (ours).")
    end_when_held: bool = Field(
        default=True, description="End early when the whole swarm has held its slots for `hold_time` (ours)."
    )

    @model_validator(mode="after")
    def _steps_bounded(self) -> EpisodeSpec:
        # compared as floats first: t_max / dt may be inf, which round() cannot turn into an int
        for name, seconds in (("t_max", self.t_max), ("hold_time", self.hold_time)):
            steps = seconds / self.dt
            if not steps <= MAX_EPISODE_STEPS:
                raise FieldError(
                    name, f"{name} / dt = {steps:.3g} steps exceeds {MAX_EPISODE_STEPS}; shorten {name} or lengthen dt"
                )
        if self.max_steps < 1:
            raise FieldError("dt", f"dt {self.dt} s is longer than t_max {self.t_max} s; an episode needs at least one step")
        return self

    @property
    def max_steps(self) -> int:
        return int(round(self.t_max / self.dt))

    @property
    def hold_steps(self) -> int:
        return int(round(self.hold_time / self.dt))


class MetricsSpec(SpecModel):
    """How the per-episode metrics read a flight."""

    response_angle_deg: float = Field(
        default=30.0,
        gt=0.0,
        lt=180.0,
        description=(
            "An obstacle encounter is answered by the first velocity whose direction differs from the one before the "
            "encounter by more than this many degrees (paper)."
        ),
    )


class _WorldFields(VersionedSpec):
    """Fields every scenario kind has."""

    name: str | None = Field(default=None, description="Display name (files shipped with ldectl set it).")
    description: str | None = Field(default=None, description="Free text shown by `scenarios show`.")
    airspace: AirspaceSpec = Field(default_factory=AirspaceSpec, description="The airspace box Ω.")
    episode: EpisodeSpec = Field(default_factory=EpisodeSpec, description="Time step and episode end.")
    drone: DroneSpec = Field(default_factory=DroneSpec, description="Drone body, limits and sensing.")
    observation: ObservationSpec = Field(default_factory=ObservationSpec, description="Observation sizes and scales.")
    spawn: SpawnSpec = Field(default_factory=SpawnSpec, description="Start grid.")
    goal: Vec3 = Field(default=(60.0, 60.0, 120.0), description="Formation centre p_goal, metres (ours: the paper gives none).")
    slot_assignment: Literal["hungarian", "fixed", "opposite"] = Field(
        default="hungarian",
        description=(
            "`hungarian`: min total squared distance (ours); `fixed`: drone i → slot i (paper); `opposite`: with "
            "`spawn.layout: formation`, drone i flies to the slot across the formation centre from its start (the "
            "matching of each slot to its point reflection; ours)."
        ),
    )
    reward: RewardSpec = Field(default_factory=RewardSpec, description="Reward terms, weights and constants.")
    energy: EnergySpec = Field(default_factory=EnergySpec, description="Energy model for the energy metric.")
    metrics: MetricsSpec = Field(default_factory=MetricsSpec, description="How the episode metrics are measured.")
    controllers: ControllersSpec = Field(
        default_factory=ControllersSpec,
        description="Parameters of the classical controllers and the CBF shield flown in this scenario.",
    )

    @model_validator(mode="after")
    def _opposite_needs_formation_spawn(self) -> _WorldFields:
        if self.slot_assignment == "opposite" and self.spawn.layout != "formation":
            raise FieldError(
                "slot_assignment", "`opposite` sends drones across the formation they start on: set spawn.layout: formation"
            )
        return self

    def spawn_points(self, slot_offsets: np.ndarray) -> np.ndarray:
        """Start points ``(N, 3)`` before jitter: the spawn grid, or the formation's slots around the goal."""
        if self.spawn.layout == "formation":
            return np.asarray(self.goal, dtype=np.float64) + slot_offsets
        return self.spawn.grid(len(slot_offsets))

    @model_validator(mode="after")
    def _goal_inside(self) -> _WorldFields:
        if not self.airspace.contains(np.asarray(self.goal)):
            raise FieldError(
                "goal",
                f"goal {list(self.goal)} lies outside the airspace "
                f"{list(self.airspace.low)}–{list(self.airspace.high)}; move it inside",
            )
        if not self.airspace.contains(np.asarray(self.spawn.origin) + [self.spawn.margin, self.spawn.margin, self.spawn.altitude]):
            raise FieldError(
                ("spawn", "origin"),
                "the spawn grid's first corner lies outside the airspace; change spawn.origin or spawn.altitude",
            )
        return self


class FixedScenarioSpec(_WorldFields):
    """A scenario with a fixed list of obstacles."""

    kind: Literal["fixed"] = Field(default="fixed", description="Scenario kind.")
    obstacles: list[ObstacleSpec] = Field(default_factory=list, max_length=256, description="Spherical obstacles.")

    @model_validator(mode="after")
    def _obstacles_placed(self) -> FixedScenarioSpec:
        origin = np.asarray(self.spawn.origin) + [self.spawn.margin, self.spawn.margin, self.spawn.altitude]
        for k, ob in enumerate(self.obstacles):
            if not self.airspace.contains(np.asarray(ob.position)):
                raise FieldError(
                    ("obstacles", k, "position"),
                    f"position {list(ob.position)} lies outside the airspace "
                    f"{list(self.airspace.low)}–{list(self.airspace.high)}; move the obstacle inside",
                )
            if np.linalg.norm(origin - np.asarray(ob.position)) < ob.radius + self.drone.body_radius:
                raise FieldError(("obstacles", k, "position"), f"the obstacle covers the spawn point {origin.tolist()}; move it")
        return self


class RandomObstaclesSpec(SpecModel):
    """Parameters of the random-scenario generator (docs/task.md#scenarios)."""

    count_min: int = Field(default=1, ge=0, le=64, description="Fewest obstacles per scenario.")
    count_max: int = Field(default=4, ge=0, le=64, description="Most obstacles per scenario.")
    radius: float = Field(default=5.0, gt=0.0, description="Obstacle radius, metres (the smallest, with `radius_max`).")
    radius_max: float | None = Field(
        default=None, gt=0.0, description="Largest obstacle radius, metres: radii are drawn uniformly from [radius, radius_max]; "
        "null: every obstacle has `radius` (ours)."
    )
    corridor_start: float = Field(default=0.25, ge=0.0, le=1.0, description="Nearest fraction of the spawn→goal segment used.")
    corridor_end: float = Field(default=0.75, ge=0.0, le=1.0, description="Farthest fraction of the spawn→goal segment used.")
    lateral_max: float = Field(default=10.0, ge=0.0, description="Largest offset from the segment, metres.")
    min_gap: float = Field(default=1.0, ge=0.0, description="Smallest surface gap between two obstacles, metres (ours).")
    speed_min: float = Field(default=0.3, ge=0.0, description="Slowest moving obstacle, m/s (ours).")
    speed_max: float = Field(default=1.5, ge=0.0, description="Fastest obstacle, m/s (paper's dynamic obstacle limit).")
    motion_kinds: list[Literal["static", "linear", "harmonic", "circular", "random_walk"]] = Field(
        default_factory=lambda: list(MOTION_KINDS), min_length=1, description="Motion kinds to draw from, uniformly."
    )
    amplitude_min: float = Field(default=2.0, gt=0.0, description="Smallest harmonic amplitude / circle radius, metres.")
    amplitude_max: float = Field(default=8.0, gt=0.0, description="Largest harmonic amplitude / circle radius, metres.")
    turn_probability: float = Field(default=0.5, ge=0.0, le=1.0, description="Heading change probability of random walks.")
    max_tries: int = Field(
        default=100, ge=1, description="Candidate draws per obstacle; an obstacle with no valid draw is left out (ours)."
    )

    @model_validator(mode="after")
    def _ranges(self) -> RandomObstaclesSpec:
        for lo, hi, what in (
            (self.count_min, self.count_max, "count_min"),
            (self.corridor_start, self.corridor_end, "corridor_start"),
            (self.speed_min, self.speed_max, "speed_min"),
            (self.amplitude_min, self.amplitude_max, "amplitude_min"),
            (self.radius, self.largest_radius, "radius"),
        ):
            if lo > hi:
                raise FieldError(what, f"minimum {lo} exceeds maximum {hi}")
        return self

    @property
    def largest_radius(self) -> float:
        """The largest radius the generator draws, metres."""
        return self.radius if self.radius_max is None else self.radius_max


class RandomScenarioSpec(_WorldFields):
    """Scenarios drawn from a seed: 1–4 obstacles in the spawn→goal corridor, any motion kind."""

    kind: Literal["random"] = Field(description="Scenario kind.")
    generator: RandomObstaclesSpec = Field(default_factory=RandomObstaclesSpec, description="Generator parameters.")

    @model_validator(mode="after")
    def _grid_spawn(self) -> RandomScenarioSpec:
        if self.spawn.layout != "grid":
            raise FieldError(("spawn", "layout"), "random scenarios draw their corridor from the spawn grid: use layout: grid")
        return self


def _scenario_kind(v: object) -> str:
    if isinstance(v, dict):
        return str(v.get("kind", "fixed"))
    return str(getattr(v, "kind", "fixed"))


from pydantic import Discriminator, Tag  # noqa: E402

ScenarioSpec = Annotated[
    Annotated[FixedScenarioSpec, Tag("fixed")] | Annotated[RandomScenarioSpec, Tag("random")],
    Discriminator(_scenario_kind),
]
scenario_adapter: TypeAdapter[ScenarioSpec] = TypeAdapter(ScenarioSpec)
