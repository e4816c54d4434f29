"""The batched world: dynamics, speed limits, spawn, slot assignment, episode ends, resets, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ldectl.sim import StepResult, World
from ldectl.sim.spawn import assign_slots, spawn_positions
from ldectl.sim.types import Observation
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.formation import LineFormation, PointsFormation, TriangleFormation
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, FixedScenarioSpec, SpawnSpec

F64 = torch.float64


def open_sky(**fields) -> FixedScenarioSpec:  # type: ignore[no-untyped-def]
    """A scenario without obstacles, no spawn jitter, dt = 0.25 s (exact in binary)."""
    fields.setdefault("episode", EpisodeSpec(dt=0.25, t_max=10.0))
    fields.setdefault("spawn", SpawnSpec(jitter=0.0))
    fields.setdefault("goal", (60.0, 60.0, 60.0))
    return FixedScenarioSpec(**fields)


def points(*pts: tuple[float, float, float]) -> PointsFormation:
    return PointsFormation(kind="points", points=list(pts))


def policy(world: World) -> torch.Tensor:
    """A deterministic scripted policy: towards the slot, swerving by the nearest neighbour."""
    obs = world.observe()
    to_slot = obs.self_features[..., 3:6]
    away = -(obs.neighbours[..., 0, :3] * obs.neighbour_mask[..., :1])
    a = 8.0 * to_slot + 3.0 * away
    return a[..., : world.action_dims]


# --------------------------------------------------------------------------- dynamics
def test_first_order_integrator() -> None:
    w = World(open_sky(), points((0.0, 0.0, 0.0)), 1, dtype=F64)
    w.reset([0])
    p0 = w.positions.clone()
    w.step(torch.tensor([[[2.0, -4.0, 1.0]]], dtype=F64))
    assert w.velocities[0, 0].tolist() == [2.0, -4.0, 1.0]
    assert (w.positions - p0)[0, 0].tolist() == [0.5, -1.0, 0.25]
    assert w.time.tolist() == [0.25]
    assert w.step_count.tolist() == [1]


def test_ball_clips_the_norm_to_v_max() -> None:
    w = World(open_sky(), points((0.0, 0.0, 0.0), (4.0, 0.0, 0.0)), 1, dtype=F64)
    w.reset([0])
    w.step(torch.tensor([[[30.0, 40.0, 0.0], [1.0, -2.0, 2.0]]], dtype=F64))
    assert w.velocities[0, 0].tolist() == pytest.approx([6.0, 8.0, 0.0])  # |(30, 40, 0)| = 50 → 10
    assert w.velocities[0, 1].tolist() == [1.0, -2.0, 2.0]  # |a| = 3 < 10: unchanged


def test_box_clips_each_axis_to_v_min_v_max() -> None:
    scenario = open_sky(drone=DroneSpec(action_space="box", v_min=0.0, v_max=10.0))
    w = World(scenario, points((0.0, 0.0, 0.0)), 1, dtype=F64)
    w.reset([0])
    w.step(torch.tensor([[[-5.0, 12.0, 3.0]]], dtype=F64))
    assert w.velocities[0, 0].tolist() == [0.0, 10.0, 3.0]
    scenario = open_sky(drone=DroneSpec(action_space="box", v_min=2.0, v_max=4.0))
    w = World(scenario, points((0.0, 0.0, 0.0)), 1, dtype=F64)
    w.reset([0])
    w.step(torch.tensor([[[0.0, 3.0, 9.0]]], dtype=F64))
    assert w.velocities[0, 0].tolist() == [2.0, 3.0, 4.0]


def test_planar_variant_holds_slot_altitude() -> None:
    scenario = open_sky(drone=DroneSpec(action_dims=2))
    formation = points((0.0, 0.0, 0.0), (4.0, 0.0, 3.0))  # slot altitudes 58.5 and 61.5
    w = World(scenario, formation, 2, dtype=F64)
    w.reset([0, 1])
    assert w.action_dims == 2
    assert torch.equal(w.positions[..., 2], w.slot_targets[..., 2])
    z0 = w.positions[..., 2].clone()
    for _ in range(5):
        w.step(torch.tensor([[[3.0, 4.0], [30.0, 0.0]]], dtype=F64).expand(2, 2, 2))
    assert torch.equal(w.positions[..., 2], z0)
    assert w.velocities[0].flatten().tolist() == pytest.approx([3.0, 4.0, 0.0, 10.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="action_dims"):
        w.step(torch.zeros(2, 2, 3, dtype=F64))


def test_actions_of_the_wrong_shape_are_refused() -> None:
    w = World(open_sky(), points((0.0, 0.0, 0.0)), 2)
    with pytest.raises(RuntimeError, match="reset"):
        w.step(torch.zeros(2, 1, 3))
    w.reset([0, 1])
    with pytest.raises(ValueError, match=r"\(2, 1, 3\)"):
        w.step(torch.zeros(1, 1, 3))


# --------------------------------------------------------------------------- spawn and slots
def test_spawn_grid_plus_bounded_seeded_jitter() -> None:
    spawn = SpawnSpec()
    grid = spawn.grid(9)
    starts = spawn_positions(grid, spawn.jitter, torch.arange(50))
    offset = starts - grid
    assert np.abs(offset[..., :2]).max() <= spawn.jitter
    assert np.abs(offset[..., :2]).max() > 0.9 * spawn.jitter  # the jitter is used
    assert np.all(offset[..., 2] == 0.0)
    assert np.array_equal(starts[7], spawn_positions(grid, spawn.jitter, torch.tensor([7]))[0])
    w = World(load_scenario("s1"), load_formation("diamond-9"), 3, dtype=F64)
    w.reset([5, 6, 7])
    assert np.allclose(w.positions.numpy(), starts[5:8])
    assert torch.equal(w.velocities, torch.zeros(3, 9, 3, dtype=F64))


def test_hungarian_beats_fixed_on_total_squared_distance() -> None:
    formation = TriangleFormation(kind="triangle", rows=4)
    scenario = load_scenario("s1")
    slots = np.asarray(scenario.goal) + formation.slot_offsets()
    start = spawn_positions(scenario.spawn.grid(10), scenario.spawn.jitter, torch.arange(20))
    hung = assign_slots(start, slots, "hungarian", planar=False)
    fixed = assign_slots(start, slots, "fixed", planar=False)
    cost = lambda s: ((start - s) ** 2).sum(axis=(1, 2))  # noqa: E731
    assert np.all(cost(hung) <= cost(fixed) + 1e-9)
    assert np.any(cost(hung) < cost(fixed) - 1.0)
    # each env's slots are a permutation of the formation's
    for e in range(20):
        assert sorted(map(tuple, hung[e].round(9))) == sorted(map(tuple, slots.round(9)))
    assert np.array_equal(fixed[0], slots)


def test_hungarian_on_a_known_swap() -> None:
    # drones spawn at x = 1 and x = 4; slots listed right-to-left: fixed crosses, hungarian does not
    start = np.array([[[1.0, 1.0, 1.0], [4.0, 1.0, 1.0]]])
    slots = np.array([[4.0, 5.0, 1.0], [1.0, 5.0, 1.0]])
    assert assign_slots(start, slots, "hungarian", planar=False)[0].tolist() == [[1.0, 5.0, 1.0], [4.0, 5.0, 1.0]]
    assert assign_slots(start, slots, "fixed", planar=False)[0].tolist() == slots.tolist()


def test_slot_targets_and_world_assignment() -> None:
    scenario = open_sky(slot_assignment="fixed")
    formation = LineFormation(kind="line", count=3)
    w = World(scenario, formation, 1, dtype=F64)
    w.reset([0])
    expect = np.asarray(scenario.goal) + formation.slot_offsets()
    assert np.allclose(w.slot_targets[0].numpy(), expect)


# --------------------------------------------------------------------------- episode end
def test_episode_ends_when_the_swarm_holds_its_slots() -> None:
    # one drone 2 m from its slot at 4 m/s, dt 0.25: arrives at step 2, then holds for 1 s = 4 steps
    scenario = open_sky(goal=(3.0, 1.0, 1.0))
    w = World(scenario, points((0.0, 0.0, 0.0)), 1, dtype=F64)
    w.reset([0])
    assert w.positions[0, 0].tolist() == [1.0, 1.0, 1.0]
    dones = []
    for k in range(1, 9):
        a = [4.0, 0.0, 0.0] if k <= 2 else [0.0, 0.0, 0.0]
        r = w.step(torch.tensor([[a]], dtype=F64))
        dones.append(bool(r.done[0]))
        if k == 5:
            assert bool(r.done[0]) and not bool(r.truncated[0])
    # states 2, 3, 4, 5 are within ε: the 4th consecutive one ends the episode, once
    assert dones == [False, False, False, False, True, False, False, False]
    assert w.finished.tolist() == [True]


def test_episode_truncated_at_t_max() -> None:
    scenario = open_sky(episode=EpisodeSpec(dt=0.5, t_max=2.0))
    w = World(scenario, points((0.0, 0.0, 0.0)), 2)
    w.reset([0, 1])
    results = [w.step(torch.zeros(2, 1, 3)) for _ in range(5)]
    assert [bool(r.done[0]) for r in results] == [False, False, False, True, False]
    assert [bool(r.truncated[1]) for r in results] == [False, False, False, True, False]
    assert w.finished_metrics(torch.ones(2, dtype=torch.bool))["steps"].tolist() == [4, 4]


def test_end_when_held_off_runs_to_t_max() -> None:
    scenario = open_sky(goal=(1.0, 1.0, 1.0), episode=EpisodeSpec(dt=0.5, t_max=2.0, end_when_held=False))
    w = World(scenario, points((0.0, 0.0, 0.0)), 1)
    w.reset([0])
    results = [w.step(torch.zeros(1, 1, 3)) for _ in range(4)]
    assert [bool(r.done[0]) for r in results] == [False, False, False, True]
    assert bool(results[-1].truncated[0])


# --------------------------------------------------------------------------- step result and shapes
def test_step_result_shapes_and_dtypes() -> None:
    w = World(load_scenario("s3"), load_formation("diamond-9"), 4)
    obs = w.reset([0, 1, 2, 3])
    assert isinstance(obs, Observation)
    assert obs.batch_shape == (4, 9)
    assert tuple(obs.neighbours.shape) == (4, 9, 8, 6)
    assert tuple(obs.obstacles.shape) == (4, 9, 4, 7)
    r = w.step(torch.zeros(4, 9, 3))
    assert isinstance(r, StepResult)
    assert tuple(r.reward.shape) == (4, 9) and r.reward.is_contiguous()
    assert tuple(r.team_reward.shape) == (4,)
    assert r.done.dtype == torch.bool and r.truncated.dtype == torch.bool
    assert set(r.terms) == {"global", "collision", "obstacle", "boundary", "arrival"}
    assert torch.allclose(sum(r.terms.values()), r.reward)
    assert torch.allclose(r.reward.mean(1), r.team_reward)
    assert tuple(w.obstacle_positions.shape) == (4, 3, 3)
    assert w.obstacle_mask.all() and tuple(w.obstacle_radius.shape) == (4, 3)
    assert w.num_envs == 4 and w.num_agents == 9 and w.action_dims == 3 and w.device == torch.device("cpu")
    assert w.seeds.tolist() == [0, 1, 2, 3]


def test_accessors_are_copies() -> None:
    w = World(load_scenario("s1"), load_formation("diamond-9"), 1)
    w.reset([0])
    p = w.positions
    p += 100.0
    assert not torch.equal(w.positions, p)


def test_one_env_and_one_drone() -> None:
    w = World(load_scenario("s3"), points((0.0, 0.0, 0.0)), 1)
    obs = w.reset([0])
    assert obs.batch_shape == (1, 1)
    assert not obs.neighbour_mask.any() and obs.neighbours.abs().max().item() == 0.0
    for _ in range(400):
        r = w.step(policy(w))
    assert r.terms["collision"].abs().max().item() == 0.0
    m = w.finished_metrics(torch.tensor([True]))
    assert np.isnan(m["min_separation_m"].item())
    assert m["mission_success"].item() in (0.0, 1.0)


def test_stepping_finished_envs_does_not_crash_or_change_metrics() -> None:
    scenario = open_sky(episode=EpisodeSpec(dt=0.5, t_max=1.0))
    w = World(scenario, points((0.0, 0.0, 0.0), (4.0, 0.0, 0.0)), 2)
    w.reset([3, 4])
    for _ in range(2):
        w.step(torch.ones(2, 2, 3))
    before = w.finished_metrics(torch.ones(2, dtype=torch.bool))
    for _ in range(3):
        r = w.step(torch.ones(2, 2, 3))
        assert not r.done.any()
    after = w.finished_metrics(torch.ones(2, dtype=torch.bool))
    for key in before:
        assert torch.equal(before[key].nan_to_num(-1), after[key].nan_to_num(-1)), key


# --------------------------------------------------------------------------- determinism and resets
def rollout(scenario: str, seeds: list[int], steps: int) -> tuple[list[torch.Tensor], World]:
    w = World(load_scenario(scenario), load_formation("diamond-9"), len(seeds))
    w.reset(seeds)
    trail = []
    for _ in range(steps):
        r = w.step(policy(w))
        trail.append(torch.cat([w.positions.flatten(1), w.obstacle_positions.flatten(1), r.reward], dim=1))
    return trail, w


@pytest.mark.parametrize("scenario", ["s8", "random"])
def test_same_seeds_same_tensors(scenario: str) -> None:
    a, wa = rollout(scenario, [11, 12, 13], 30)
    b, wb = rollout(scenario, [11, 12, 13], 30)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    ma, mb = wa.finished_metrics(torch.ones(3, dtype=torch.bool)), wb.finished_metrics(torch.ones(3, dtype=torch.bool))
    assert all(torch.equal(ma[k].nan_to_num(-1), mb[k].nan_to_num(-1)) for k in ma)


@pytest.mark.parametrize("scenario", ["s8", "random"])
def test_same_seed_same_episode_at_any_batch_position(scenario: str) -> None:
    big, _ = rollout(scenario, [40, 41, 42, 43, 44], 30)
    small, _ = rollout(scenario, [42], 30)
    assert all(torch.allclose(x[2], y[0], atol=1e-5) for x, y in zip(big, small, strict=True))
    other, _ = rollout(scenario, [43], 30)
    assert not torch.allclose(big[-1][2], other[-1][0])


def test_reset_at_leaves_other_envs_untouched() -> None:
    w = World(load_scenario("s8"), load_formation("diamond-9"), 3)
    w.reset([1, 2, 3])
    for _ in range(10):
        w.step(policy(w))
    keep = torch.tensor([True, False, True])
    snapshot = (w.positions, w.velocities, w.obstacle_positions, w.obstacle_velocities, w.time, w.step_count)
    metrics = w.finished_metrics(keep)
    w.reset_at(~keep, [99])
    after = (w.positions, w.velocities, w.obstacle_positions, w.obstacle_velocities, w.time, w.step_count)
    for x, y in zip(snapshot, after, strict=True):
        assert torch.equal(x[keep], y[keep])
    again = w.finished_metrics(keep)
    assert all(torch.equal(metrics[k].nan_to_num(-1), again[k].nan_to_num(-1)) for k in metrics)
    # the reset env is a fresh episode of seed 99
    fresh = World(load_scenario("s8"), load_formation("diamond-9"), 1)
    fresh.reset([99])
    assert torch.equal(w.positions[1], fresh.positions[0])
    assert torch.equal(w.obstacle_velocities[1], fresh.obstacle_velocities[0])
    assert w.step_count.tolist() == [10, 0, 10] and w.seeds.tolist() == [1, 99, 3]
    # and it steps like one
    w.step(policy(w))
    fresh.step(policy(fresh))
    assert torch.allclose(w.positions[1], fresh.positions[0], atol=1e-5)


def test_bad_seeds_are_refused() -> None:
    w = World(load_scenario("s1"), load_formation("diamond-9"), 2)
    with pytest.raises(ValueError, match="one seed per environment"):
        w.reset([1])
    with pytest.raises(ValueError, match="non-negative"):
        w.reset([1, -2])
    with pytest.raises(ValueError, match="integers"):
        w.reset([1.5, 2])
    w.reset(torch.tensor([5, 6]))
    with pytest.raises(ValueError, match="one seed per environment"):
        w.reset_at(torch.tensor([True, True]), [1])
    w.reset_at(torch.tensor([False, False]), [])


def test_the_pair_is_checked() -> None:
    from ldectl.errors import SpecError

    with pytest.raises(SpecError):
        World(open_sky(goal=(1.0, 1.0, 1.0)), LineFormation(kind="line", count=5), 1)
