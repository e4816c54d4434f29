"""Physics beyond the paper: second-order dynamics, latencies, sensing noise, formation spawn and swaps.

Every trajectory is checked against values worked out by hand; the paper's
first-order model is covered by test_sim_world.py and must not change.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from ldectl.errors import SpecError
from ldectl.sim import World
from ldectl.sim.random_scenarios import random_obstacles
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.formation import LineFormation, PointsFormation
from ldectl.specs.loading import build
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, FixedScenarioSpec, ObservationSpec, SpawnSpec

pytestmark = pytest.mark.usefixtures("one_thread")
F64 = torch.float64


def open_sky(**fields) -> FixedScenarioSpec:  # type: ignore[no-untyped-def]
    """No obstacles, no jitter, dt = 0.25 s (exact in binary), a long episode."""
    fields.setdefault("episode", EpisodeSpec(dt=0.25, t_max=20.0, end_when_held=False))
    fields.setdefault("spawn", SpawnSpec(jitter=0.0))
    fields.setdefault("goal", (60.0, 60.0, 60.0))
    return FixedScenarioSpec(**fields)


def one_drone() -> PointsFormation:
    return PointsFormation(kind="points", points=[(0.0, 0.0, 0.0)])


def fly(world: World, command: list[float], steps: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Positions and velocities of drone 0 after each of ``steps`` steps of one constant command."""
    out = []
    action = torch.tensor(command, dtype=world.dtype).expand(world.num_envs, world.num_agents, len(command))
    for _ in range(steps):
        world.step(action)
        out.append((world.positions[0, 0].numpy().copy(), world.velocities[0, 0].numpy().copy()))
    return out


# --------------------------------------------------------------------------- specs
def test_acceleration_options_need_second_order_dynamics() -> None:
    with pytest.raises(ValueError, match="a_max"):
        DroneSpec(a_max=5.0)
    with pytest.raises(ValueError, match="velocity_lag"):
        DroneSpec(velocity_lag=0.5)
    drone = DroneSpec(dynamics="double_integrator", a_max=5.0)
    assert drone.braking_deceleration(0.1) == 5.0 and drone.velocity_is_state
    assert not DroneSpec().velocity_is_state and DroneSpec().braking_deceleration(0.1) == float("inf")
    assert DroneSpec(command_latency_steps=2).velocity_is_state
    # a lag of 0.5 s at dt 0.1: λ = 0.2, and full speed backwards brakes at 0.2·10/0.1 = 20 m/s²
    lagged = DroneSpec(dynamics="double_integrator", a_max=30.0, velocity_lag=0.5)
    assert lagged.step_blend(0.1) == pytest.approx(0.2) and lagged.braking_deceleration(0.1) == pytest.approx(20.0)


def test_opposite_slots_need_a_formation_spawn() -> None:
    with pytest.raises(SpecError, match="spawn.layout: formation"):
        build({"slot_assignment": "opposite"}, "scenario", "test")
    with pytest.raises(SpecError, match="layout"):
        build({"kind": "random", "spawn": {"layout": "formation"}}, "scenario", "test")


# --------------------------------------------------------------------------- second-order dynamics
def test_double_integrator_accelerates_at_a_max_then_cruises() -> None:
    # a_max = 2 m/s², dt = 0.25 s: the velocity gains 0.5 m/s per step up to the 4 m/s command,
    # and p = ½·a·t² while accelerating (the step's mean velocity moves it): 0.0625·k² m after k steps
    drone = DroneSpec(dynamics="double_integrator", a_max=2.0)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    start = world.positions[0, 0].numpy().copy()
    track = fly(world, [4.0, 0.0, 0.0], 12)
    for k, (position, velocity) in enumerate(track, start=1):
        speed = min(0.5 * k, 4.0)
        assert velocity == pytest.approx([speed, 0.0, 0.0])
        # 8 steps to reach 4 m/s (4 m covered), then 1 m per step at 4 m/s
        travelled = 0.0625 * k * k if k <= 8 else 4.0 + (k - 8) * 1.0
        assert position - start == pytest.approx([travelled, 0.0, 0.0])


def test_acceleration_limit_clips_the_change_not_each_axis() -> None:
    # from rest toward (3, 4, 0): the change is capped at a_max·dt = 0.5 m/s along that direction
    drone = DroneSpec(dynamics="double_integrator", a_max=2.0)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    (_, velocity), = fly(world, [3.0, 4.0, 0.0], 1)
    assert velocity == pytest.approx([0.3, 0.4, 0.0])


def test_velocity_lag_moves_a_fraction_of_the_way_each_step() -> None:
    # τ = 0.5 s, dt = 0.25 s: λ = 0.5, so v_k = 8·(1 − 0.5^k) and p_k = Σ dt·(v_(i−1) + v_i)/2
    drone = DroneSpec(dynamics="double_integrator", velocity_lag=0.5)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    start = world.positions[0, 0].numpy().copy()
    expected_v = [0.0]
    expected_p = 0.0
    for position, velocity in fly(world, [8.0, 0.0, 0.0], 5):
        expected_v.append(8.0 * (1.0 - 0.5 ** len(expected_v)))
        expected_p += 0.25 * (expected_v[-2] + expected_v[-1]) / 2.0
        assert velocity[0] == pytest.approx(expected_v[-1])
        assert position[0] - start[0] == pytest.approx(expected_p)
    assert expected_v[1:4] == [4.0, 6.0, 7.0]


def test_double_integrator_stops_under_the_limit_too() -> None:
    # cruising at 4 m/s, a zero command brakes by 0.5 m/s per step: 8 steps, 4 m (v²/2a)
    drone = DroneSpec(dynamics="double_integrator", a_max=2.0)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    fly(world, [4.0, 0.0, 0.0], 8)
    cruising = world.positions[0, 0, 0].item()
    track = fly(world, [0.0, 0.0, 0.0], 9)
    assert track[7][1] == pytest.approx([0.0, 0.0, 0.0])
    assert track[8][0][0] - cruising == pytest.approx(4.0)


def test_planar_double_integrator_stays_at_its_altitude() -> None:
    drone = DroneSpec(dynamics="double_integrator", a_max=2.0, action_dims=2)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    z = world.positions[0, 0, 2].item()
    position, velocity = fly(world, [0.0, 4.0], 3)[-1]
    assert velocity == pytest.approx([0.0, 1.5, 0.0]) and position[2] == z


def test_metrics_see_the_mean_velocity_of_each_step() -> None:
    # 8 steps from rest at a_max = 2: 4 m flown, every step's mean velocity counted for its dt
    drone = DroneSpec(dynamics="double_integrator", a_max=2.0)
    world = World(open_sky(drone=drone, episode=EpisodeSpec(dt=0.25, t_max=2.0, end_when_held=False)), one_drone(), 1,
                  dtype=F64)
    world.reset([0])
    fly(world, [4.0, 0.0, 0.0], 8)
    metrics = world.finished_metrics(torch.tensor([True]))
    assert metrics["path_length_m"].item() == pytest.approx(4.0)


# --------------------------------------------------------------------------- latencies
def test_command_latency_applies_each_command_later() -> None:
    drone = DroneSpec(command_latency_steps=2)
    world = World(open_sky(drone=drone), one_drone(), 1, dtype=F64)
    world.reset([0])
    start = world.positions[0, 0].numpy().copy()
    for k, speed in enumerate([1.0, 2.0, 3.0, 4.0]):
        world.step(torch.tensor([[[speed, 0.0, 0.0]]], dtype=F64))
        applied = [0.0, 0.0, 1.0, 2.0][k]  # the command of two steps earlier (zero after the reset)
        assert world.velocities[0, 0, 0].item() == applied
    assert world.positions[0, 0, 0].item() - start[0] == pytest.approx(0.25 * 3.0)
    world.reset([0])  # a reset drops the commands in flight
    world.step(torch.tensor([[[5.0, 0.0, 0.0]]], dtype=F64))
    assert world.velocities[0, 0, 0].item() == 0.0


def test_sensing_latency_shows_the_state_of_earlier_steps() -> None:
    formation = LineFormation(kind="line", count=3)
    plain = World(open_sky(), formation, 2, dtype=F64)
    late = World(open_sky(observation=ObservationSpec(latency_steps=2)), formation, 2, dtype=F64)
    fresh = [plain.reset([3, 4])]
    first = late.reset([3, 4])
    torch.testing.assert_close(first.self_features, fresh[0].self_features)
    seen = []
    for k in range(5):
        action = torch.full((2, 3, 3), 1.0 + k, dtype=F64)
        fresh.append(plain.step(action).obs)
        seen.append(late.step(action).obs)
    # after step t the drones see the state after step t − 2 (the spawn state until then)
    for t, obs in enumerate(seen, start=1):
        torch.testing.assert_close(obs.neighbours, fresh[max(t - 2, 0)].neighbours)
        torch.testing.assert_close(obs.self_features, fresh[max(t - 2, 0)].self_features)
    torch.testing.assert_close(late.observe().self_features, seen[-1].self_features)
    # the state itself is not delayed
    torch.testing.assert_close(late.positions, plain.positions)


def test_sensing_latency_restarts_with_a_reset() -> None:
    late = World(open_sky(observation=ObservationSpec(latency_steps=3)), LineFormation(kind="line", count=2), 2, dtype=F64)
    late.reset([0, 1])
    for _ in range(4):
        late.step(torch.ones(2, 2, 3, dtype=F64))
    late.reset_at(torch.tensor([True, False]), [7])
    spawn = World(open_sky(), LineFormation(kind="line", count=2), 1, dtype=F64).reset([7])
    torch.testing.assert_close(late.observe().self_features[0], spawn.self_features[0])


# --------------------------------------------------------------------------- sensing noise
def noisy_sky(position_noise: float = 0.5, velocity_noise: float = 0.2) -> FixedScenarioSpec:
    observation = ObservationSpec(position_noise=position_noise, velocity_noise=velocity_noise)
    return open_sky(observation=observation)


def test_noise_is_reproducible_per_episode_and_leaves_the_state_exact() -> None:
    formation = LineFormation(kind="line", count=4)
    a = World(noisy_sky(), formation, 3, dtype=F64)
    b = World(noisy_sky(), formation, 1, dtype=F64)
    clean = World(open_sky(), formation, 1, dtype=F64)
    obs_a, obs_b, obs_clean = a.reset([5, 9, 11]), b.reset([9]), clean.reset([9])
    torch.testing.assert_close(obs_a.self_features[1], obs_b.self_features[0])  # same episode, other batch place
    assert not torch.allclose(obs_b.self_features, obs_clean.self_features)
    step = torch.ones(3, 4, 3, dtype=F64)
    torch.testing.assert_close(a.step(step).obs.neighbours[1], b.step(step[:1]).obs.neighbours[0])
    clean.step(step[:1])
    torch.testing.assert_close(b.positions, clean.positions)


def test_noise_shifts_own_features_together_and_spares_padding() -> None:
    formation = LineFormation(kind="line", count=2)
    noisy, clean = World(noisy_sky(), formation, 64, dtype=F64), World(open_sky(), formation, 64, dtype=F64)
    seeds = list(range(64))
    n, c = noisy.reset(seeds), clean.reset(seeds)
    d = (n.self_features - c.self_features) * 10.0  # back to metres (position_scale 10)
    # one own-position error e: slot and goal offsets move by −e, together
    torch.testing.assert_close(d[..., 3:6], d[..., 6:9])
    errors = d[..., 3:6].reshape(-1)
    assert 0.4 < errors.std().item() < 0.6 and abs(errors.mean().item()) < 0.1
    # neighbour slots beyond the one real neighbour stay exact zeros
    assert torch.equal(n.neighbours[:, :, 1:], torch.zeros_like(n.neighbours[:, :, 1:]))
    rel = (n.neighbours[..., 0, :3] - c.neighbours[..., 0, :3]) * 10.0
    assert 0.4 < rel.std().item() < 0.6
    vel = (n.neighbours[..., 0, 3:6] - c.neighbours[..., 0, 3:6]) * 10.0  # velocity_scale 10
    assert 0.15 < vel.std().item() < 0.25


# --------------------------------------------------------------------------- formation spawn, swaps
def test_swap_spawns_on_the_formation_and_flies_to_the_opposite_slot() -> None:
    scenario = load_scenario("swap")
    formation = load_formation("diamond-9")
    world = World(scenario, formation, 2, dtype=F64)
    world.reset([0, 1])
    slots = np.asarray(scenario.goal) + formation.slot_offsets()
    start = world.positions.numpy()
    assert np.abs(start - slots).max() <= scenario.spawn.jitter + 1e-9  # drone i starts on slot i
    targets = world.slot_targets.numpy()
    mirrored = 2.0 * np.asarray(scenario.goal) - slots  # the diamond is point-symmetric
    np.testing.assert_allclose(targets[0], mirrored, atol=1e-9)
    centre = int(np.argmin(np.linalg.norm(formation.slot_offsets(), axis=1)))
    np.testing.assert_allclose(targets[0, centre], slots[centre], atol=1e-9)  # the centre holds


def test_opposite_swaps_the_ends_of_a_row() -> None:
    # a row of three: the ends swap, the middle stays
    world = World(open_sky(spawn=SpawnSpec(layout="formation", jitter=0.0), slot_assignment="opposite"),
                  LineFormation(kind="line", count=3), 1, dtype=F64)
    world.reset([0])
    np.testing.assert_allclose(world.slot_targets[0].numpy(), world.positions[0].numpy()[[2, 1, 0]])


def test_opposite_matches_the_nearest_reflection_without_point_symmetry() -> None:
    # a right triangle is not point-symmetric: each drone still gets a distinct slot, and the matching of
    # reflections (through the centroid) to slots has the least total squared distance of all six
    world = World(open_sky(spawn=SpawnSpec(layout="formation", jitter=0.0), slot_assignment="opposite"),
                  PointsFormation(kind="points", points=[(0.0, 0.0, 0.0), (6.0, 0.0, 0.0), (0.0, 6.0, 0.0)]), 1,
                  dtype=F64)
    world.reset([0])
    start, targets = world.positions[0].numpy(), world.slot_targets[0].numpy()
    mirrored = 2.0 * start.mean(axis=0) - start
    cost = lambda order: float(((mirrored - start[list(order)]) ** 2).sum())  # noqa: E731
    best = min(cost(order) for order in itertools.permutations(range(3)))
    assert float(((mirrored - targets) ** 2).sum()) == pytest.approx(best)
    assert sorted(map(tuple, targets.round(6))) == sorted(map(tuple, start.round(6)))


def test_generator_radius_range() -> None:
    spec = build({"kind": "random", "generator": {"count_min": 8, "count_max": 8, "radius": 2.0, "radius_max": 4.0,
                                                   "lateral_max": 20.0}}, "scenario", "test")
    radii = [ob.radius for seed in range(5) for ob in random_obstacles(spec, seed, 9)]
    assert min(radii) >= 2.0 and max(radii) <= 4.0 and max(radii) - min(radii) > 1.0
    fixed = load_scenario("random")
    assert {ob.radius for seed in range(5) for ob in random_obstacles(fixed, seed, 9)} == {5.0}


# --------------------------------------------------------------------------- exact replay
def test_the_world_tape_rebuilds_every_physics_option_exactly() -> None:
    from ldectl.training.world_tape import WorldTape

    scenario = load_scenario("dense-a5").model_copy(update={
        "observation": ObservationSpec(max_obstacles=8, position_noise=0.3, velocity_noise=0.1, latency_steps=2),
        "drone": DroneSpec(dynamics="double_integrator", a_max=5.0, velocity_lag=0.2, command_latency_steps=1),
    })
    formation = LineFormation(kind="line", count=3)
    world = World(scenario, formation, 3, dtype=F64)
    tape = WorldTape(world)
    world.reset([4, 5, 6])
    generator = torch.Generator().manual_seed(0)
    for step in range(12):
        if step == 7:  # one slot restarts mid-way, as in training
            done = torch.tensor([False, True, False])
            world.reset_at(done, [9])
            tape.restart(done)
        actions = torch.rand(3, 3, 3, generator=generator, dtype=F64) * 8.0 - 4.0
        tape.record(actions)
        world.step(actions)
        tape.advance()
    expected = world.observe()
    rebuilt = World(scenario, formation, 3, dtype=F64)
    copy = WorldTape(rebuilt)
    state = {key: value.clone() for key, value in tape.state_tensors().items()}
    state["world/seeds"] = world.seeds
    obs = copy.restore(state)
    assert copy.matches(state)
    torch.testing.assert_close(obs.self_features, expected.self_features)
    torch.testing.assert_close(obs.obstacles, expected.obstacles)
