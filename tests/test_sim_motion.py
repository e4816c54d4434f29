"""Obstacle motion in the batched world: each motion kind against hand-computed positions."""

from __future__ import annotations

import math

import pytest
import torch

from ldectl.sim import World
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.formation import PointsFormation
from ldectl.specs.obstacles import ObstacleSpec
from ldectl.specs.scenario import EpisodeSpec, FixedScenarioSpec, SpawnSpec

ONE_DRONE = PointsFormation(kind="points", points=[(0.0, 0.0, 0.0)])


def world_with(obstacles: list[dict], *, dt: float = 0.5, num_envs: int = 1, t_max: float = 40.0) -> World:
    scenario = FixedScenarioSpec(
        episode=EpisodeSpec(dt=dt, t_max=t_max),
        spawn=SpawnSpec(jitter=0.0),
        goal=(100.0, 100.0, 100.0),
        obstacles=[ObstacleSpec(**o) for o in obstacles],
    )
    w = World(scenario, ONE_DRONE, num_envs, dtype=torch.float64)
    w.reset(list(range(num_envs)))
    return w


def hover(w: World, steps: int) -> None:
    for _ in range(steps):
        w.step(torch.zeros(w.num_envs, w.num_agents, w.action_dims, dtype=torch.float64))


def test_static_obstacle_never_moves() -> None:
    w = world_with([{"position": (50.0, 60.0, 70.0)}])
    hover(w, 5)
    assert w.obstacle_positions[0, 0].tolist() == [50.0, 60.0, 70.0]
    assert w.obstacle_velocities.abs().max().item() == 0.0


def test_harmonic_s7_peaks_at_quarter_period() -> None:
    # s7: z(t) = 60 + 8 sin(0.2π t); at t = 2.5 s the sine is 1 and the velocity 0
    w = World(load_scenario("s7"), load_formation("diamond-9"), 2, dtype=torch.float64)
    w.reset([0, 1])
    assert w.obstacle_positions[0, 1].tolist() == pytest.approx([50.0, 30.0, 60.0])
    hover_steps = round(2.5 / w.dt)
    for _ in range(hover_steps):
        w.step(torch.zeros(2, w.num_agents, 3, dtype=torch.float64))
    assert w.time[0].item() == pytest.approx(2.5)
    assert w.obstacle_positions[0, 1].tolist() == pytest.approx([50.0, 30.0, 68.0], abs=1e-9)
    assert w.obstacle_velocities[0, 1].tolist() == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    # the other two spheres of s7 are static
    assert w.obstacle_positions[0, 0].tolist() == [30.0, 30.0, 60.0]


def test_harmonic_with_phase_and_axis() -> None:
    # p(t) = p0 + A sin(ωt + φ) axis/|axis|, with A = 4, ω = π/2, φ = π/6, axis (3, 4, 0)
    motion = {"kind": "harmonic", "amplitude": 4.0, "omega": math.pi / 2, "phase": math.pi / 6, "axis": (3.0, 4.0, 0.0)}
    w = world_with([{"position": (50.0, 50.0, 50.0), "motion": motion}], dt=0.5)
    hover(w, 2)  # t = 1: sin(π/2 + π/6) = cos(π/6) = √3/2
    s = math.sqrt(3) / 2
    assert w.obstacle_positions[0, 0].tolist() == pytest.approx([50 + 4 * s * 0.6, 50 + 4 * s * 0.8, 50.0])
    # velocity A ω cos(ωt + φ) axis: cos(2π/3) = −1/2
    assert w.obstacle_velocities[0, 0].tolist() == pytest.approx([-math.pi * 0.6, -math.pi * 0.8, 0.0])


@pytest.mark.parametrize(("plane", "axes"), [("xy", (0, 1)), ("xz", (0, 2)), ("yz", (1, 2))])
def test_circular_position_and_velocity(plane: str, axes: tuple[int, int]) -> None:
    # centre (50, 50, 50), radius 6, ω = π/4, at t = 1 s: angle π/4
    motion = {"kind": "circular", "radius": 6.0, "omega": math.pi / 4, "plane": plane}
    w = world_with([{"position": (50.0, 50.0, 50.0), "motion": motion}], dt=0.5)
    start = [50.0, 50.0, 50.0]
    start[axes[0]] += 6.0
    assert w.obstacle_positions[0, 0].tolist() == pytest.approx(start)
    hover(w, 2)
    expect = [50.0, 50.0, 50.0]
    expect[axes[0]] += 6.0 * math.cos(math.pi / 4)
    expect[axes[1]] += 6.0 * math.sin(math.pi / 4)
    assert w.obstacle_positions[0, 0].tolist() == pytest.approx(expect)
    vel = [0.0, 0.0, 0.0]
    vel[axes[0]] = -6.0 * math.pi / 4 * math.sin(math.pi / 4)
    vel[axes[1]] = 6.0 * math.pi / 4 * math.cos(math.pi / 4)
    assert w.obstacle_velocities[0, 0].tolist() == pytest.approx(vel)
    assert torch.linalg.vector_norm(w.obstacle_velocities[0, 0]).item() == pytest.approx(6.0 * math.pi / 4)


def test_linear_reflects_at_the_wall() -> None:
    # x: 145 → 149 → 153 mirrored to 147 (velocity flips) → 143
    w = world_with([{"position": (145.0, 50.0, 50.0), "motion": {"kind": "linear", "velocity": (4.0, 1.0, 0.0)}}], dt=1.0)
    xs, vxs = [], []
    for _ in range(3):
        hover(w, 1)
        xs.append(w.obstacle_positions[0, 0, 0].item())
        vxs.append(w.obstacle_velocities[0, 0, 0].item())
    assert xs == pytest.approx([149.0, 147.0, 143.0])
    assert vxs == pytest.approx([4.0, -4.0, -4.0])
    assert w.obstacle_positions[0, 0, 1].item() == pytest.approx(53.0)  # y keeps going


def test_linear_reflects_at_the_floor() -> None:
    # z: 2 − 3 = −1, mirrored to 1 with the velocity flipped; then 1 + 3 = 4
    w = world_with([{"position": (50.0, 50.0, 2.0), "motion": {"kind": "linear", "velocity": (0.0, 0.0, -3.0)}}], dt=1.0)
    hover(w, 1)
    assert w.obstacle_positions[0, 0, 2].item() == pytest.approx(1.0)
    assert w.obstacle_velocities[0, 0, 2].item() == pytest.approx(3.0)
    hover(w, 1)
    assert w.obstacle_positions[0, 0, 2].item() == pytest.approx(4.0)


def walk_world(turn_probability: float, num_envs: int = 3) -> World:
    motion = {"kind": "random_walk", "speed": 1.2, "turn_probability": turn_probability}
    return world_with([{"position": (75.0, 75.0, 75.0), "motion": motion}], dt=0.1, num_envs=num_envs)


def test_random_walk_keeps_its_speed_in_the_horizontal_plane() -> None:
    w = walk_world(0.5)
    for _ in range(30):
        hover(w, 1)
        v = w.obstacle_velocities[:, 0]
        assert torch.linalg.vector_norm(v[:, :2], dim=-1).tolist() == pytest.approx([1.2] * 3)
        assert v[:, 2].abs().max().item() == 0.0
        assert w.obstacle_positions[:, 0, 2].tolist() == pytest.approx([75.0] * 3)


def test_random_walk_turns_exactly_as_often_as_asked() -> None:
    never, always = walk_world(0.0), walk_world(1.0)
    v0_never, v0_always = never.obstacle_velocities[:, 0].clone(), always.obstacle_velocities[:, 0].clone()
    headings = []
    for _ in range(5):
        hover(never, 1)
        hover(always, 1)
        assert torch.equal(never.obstacle_velocities[:, 0], v0_never)
        headings.append(always.obstacle_velocities[:, 0].clone())
    assert not torch.equal(headings[0], v0_always)
    assert all(not torch.equal(a, b) for a, b in zip(headings[:-1], headings[1:], strict=True))
    # moving straight for 5 steps at 1.2 m/s
    moved = never.obstacle_positions[:, 0] - torch.tensor([75.0, 75.0, 75.0], dtype=torch.float64)
    assert torch.linalg.vector_norm(moved, dim=-1).tolist() == pytest.approx([0.6] * 3)


def test_random_walk_headings_are_determined_by_the_seed() -> None:
    a, b = walk_world(0.5), walk_world(0.5)
    b.reset([0, 1, 2])
    trail_a, trail_b = [], []
    for _ in range(20):
        hover(a, 1)
        hover(b, 1)
        trail_a.append(a.obstacle_velocities.clone())
        trail_b.append(b.obstacle_velocities.clone())
    assert all(torch.equal(x, y) for x, y in zip(trail_a, trail_b, strict=True))
    # different seeds in one batch walk differently
    assert not torch.equal(trail_a[-1][0], trail_a[-1][1])
    # the same seed in another batch position and size walks the same way
    single = walk_world(0.5, num_envs=1)
    single.reset([2])
    for step in range(20):
        hover(single, 1)
        assert torch.equal(single.obstacle_velocities[0], trail_a[step][2])


def test_s8_walk_is_half_turning() -> None:
    w = World(load_scenario("s8"), load_formation("diamond-9"), 64)
    w.reset(list(range(64)))
    turns = 0
    prev = w.obstacle_velocities[:, 0].clone()
    for _ in range(20):
        w.step(torch.zeros(64, w.num_agents, 3))
        v = w.obstacle_velocities[:, 0]
        turns += int((~torch.isclose(v, prev).all(-1)).sum())
        prev = v.clone()
    assert 0.4 < turns / (64 * 20) < 0.6  # p = 0.5 per step
