"""Random scenarios (docs/task.md#scenarios): obstacle layouts in the spawn→goal corridor, drawn from one seed.

Every number comes from :class:`~ldectl.sim.hashing.CounterStream` (a hash of
the episode seed and a draw counter), not from a library generator, so a seed
gives the same layout on every machine and with every NumPy or torch version.

Each candidate obstacle uses a fixed block of draws (choices ours where docs/task.md#scenarios
is silent): its place along the segment (uniform fraction), its lateral offset
(uniform over a disc perpendicular to the segment), its motion kind (uniform
over ``motion_kinds``), speed (uniform in [speed_min, speed_max]), a direction
uniform on the unit sphere (linear velocity, harmonic axis), an amplitude or
circle radius (uniform), a phase (uniform in [0, 2π)), a circle plane (xy, xz
or yz), turning sense and, with ``radius_max``, the radius (uniform in
[radius, radius_max]); ω = speed / amplitude.

A candidate is rejected and redrawn (at most ``generator.max_tries`` times,
then that obstacle is dropped) when its centre or its position at t = 0 leaves the
airspace, when it covers the spawn point or touches a (jittered) spawn grid
point at t = 0, or when its surface comes within ``min_gap`` of an obstacle
already placed (at t = 0).
"""

from __future__ import annotations

import math

import numpy as np

from ldectl.sim.hashing import STREAM_LAYOUT, CounterStream
from ldectl.specs.obstacles import (
    CircularMotion,
    HarmonicMotion,
    LinearMotion,
    ObstacleSpec,
    RandomWalkMotion,
    StaticMotion,
)
from ldectl.specs.scenario import FixedScenarioSpec, RandomObstaclesSpec, RandomScenarioSpec

_DRAWS_PER_TRY = 12
_PLANES = ("xy", "xz", "yz")
_PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def corridor_start(spec: RandomScenarioSpec | FixedScenarioSpec, num_agents: int) -> np.ndarray:
    """Start of the corridor: the centre of the spawn grid (planar worlds: at the goal's altitude,
    where their drones fly)."""
    start = spec.spawn.grid(num_agents).mean(axis=0)
    if spec.drone.action_dims == 2:
        start[2] = spec.goal[2]
    return start


def _perpendicular_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(direction, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(direction, e1)


def random_obstacles(spec: RandomScenarioSpec, seed: int, num_agents: int) -> list[ObstacleSpec]:
    """The obstacles of the episode with seed ``seed`` for a swarm of ``num_agents`` drones."""
    gen = spec.generator
    draws = CounterStream(seed, STREAM_LAYOUT)
    count = gen.count_min + min(int(draws.draw(1)[0] * (gen.count_max - gen.count_min + 1)), gen.count_max - gen.count_min)
    start = corridor_start(spec, num_agents)
    segment = np.asarray(spec.goal, dtype=np.float64) - start
    length = float(np.linalg.norm(segment))
    direction = segment / length if length > 0 else np.array([1.0, 0.0, 0.0])
    e1, e2 = _perpendicular_basis(direction)
    low, high = np.asarray(spec.airspace.low), np.asarray(spec.airspace.high)
    spawn_point = np.asarray(spec.spawn.origin) + [spec.spawn.margin, spec.spawn.margin, spec.spawn.altitude]
    spawn_grid = spec.spawn.grid(num_agents)
    spawn_gap = spec.drone.body_radius + spec.spawn.jitter
    placed: list[tuple[np.ndarray, float]] = []  # (position at t = 0, radius)
    out: list[ObstacleSpec] = []
    for _ in range(count):
        for _ in range(gen.max_tries):
            u = draws.draw(_DRAWS_PER_TRY)
            r = gen.radius if gen.radius_max is None else gen.radius + u[11] * (gen.radius_max - gen.radius)
            frac = gen.corridor_start + u[0] * (gen.corridor_end - gen.corridor_start)
            lateral, angle = gen.lateral_max * math.sqrt(u[1]), 2.0 * math.pi * u[2]
            centre = start + frac * segment + lateral * (math.cos(angle) * e1 + math.sin(angle) * e2)
            kind = gen.motion_kinds[min(int(u[3] * len(gen.motion_kinds)), len(gen.motion_kinds) - 1)]
            motion, at_zero = _motion(kind, u, gen, centre)
            inside = np.all((centre >= low) & (centre <= high)) and np.all((at_zero >= low) & (at_zero <= high))
            if not inside or np.linalg.norm(spawn_point - centre) < r + spec.drone.body_radius:
                continue
            if np.any(np.linalg.norm(spawn_grid - at_zero, axis=1) - r < spawn_gap):
                continue
            if any(np.linalg.norm(at_zero - p) - r - rp < gen.min_gap for p, rp in placed):
                continue
            placed.append((at_zero, r))
            out.append(ObstacleSpec(position=tuple(float(c) for c in centre), radius=r, motion=motion))
            break
    return out


Motion = StaticMotion | LinearMotion | HarmonicMotion | CircularMotion | RandomWalkMotion


def _motion(kind: str, u: np.ndarray, gen: RandomObstaclesSpec, centre: np.ndarray) -> tuple[Motion, np.ndarray]:
    """The motion model drawn from one try's block ``u``, and the obstacle's centre at t = 0."""
    speed = gen.speed_min + u[4] * (gen.speed_max - gen.speed_min)
    z = 2.0 * u[5] - 1.0
    az = 2.0 * math.pi * u[6]
    direction = np.array([math.sqrt(max(0.0, 1.0 - z * z)) * math.cos(az), math.sqrt(max(0.0, 1.0 - z * z)) * math.sin(az), z])
    amplitude = gen.amplitude_min + u[7] * (gen.amplitude_max - gen.amplitude_min)
    phase = 2.0 * math.pi * u[8]
    if kind == "static":
        return StaticMotion(), centre
    if kind == "linear":
        return LinearMotion(kind="linear", velocity=tuple(float(c) for c in speed * direction)), centre
    if kind == "harmonic":
        motion = HarmonicMotion(
            kind="harmonic", amplitude=amplitude, omega=speed / amplitude, phase=phase, axis=tuple(float(c) for c in direction)
        )
        return motion, centre + amplitude * math.sin(phase) * direction
    if kind == "circular":
        plane = _PLANES[min(int(u[9] * 3), 2)]
        sense = 1.0 if u[10] < 0.5 else -1.0
        motion = CircularMotion(kind="circular", radius=amplitude, omega=sense * speed / amplitude, phase=phase, plane=plane)
        a, b = _PLANE_AXES[plane]
        at_zero = centre.copy()
        at_zero[a] += amplitude * math.cos(phase)
        at_zero[b] += amplitude * math.sin(phase)
        return motion, at_zero
    return RandomWalkMotion(kind="random_walk", speed=speed, turn_probability=gen.turn_probability), centre


def random_scenario(spec: RandomScenarioSpec, seed: int, num_agents: int) -> FixedScenarioSpec:
    """The scenario a world draws for episode seed ``seed``, as a fixed scenario (for display and saving)."""
    fields = spec.model_dump(exclude={"kind", "generator", "name"})
    name = f"{spec.name or 'random'}-{seed}"
    return FixedScenarioSpec(**fields, kind="fixed", name=name, obstacles=random_obstacles(spec, seed, num_agents))


def random_scenarios(spec: RandomScenarioSpec, n: int, seed: int, num_agents: int) -> list[FixedScenarioSpec]:
    """``n`` scenarios: the i-th is the layout of episode seed ``seed + i`` (the seeds ``eval --random n --seed s`` uses)."""
    return [random_scenario(spec, seed + i, num_agents) for i in range(n)]
