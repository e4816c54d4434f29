"""Random scenarios (docs/task.md#scenarios): seeded, inside the corridor, non-overlapping, and what the world flies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ldectl.sim import World, random_obstacles, random_scenario, random_scenarios
from ldectl.sim.bench import bench_env
from ldectl.sim.hashing import CounterStream, combine, mix32, seed_key, uniform
from ldectl.sim.motion import ObstacleLayout
from ldectl.sim.random_scenarios import corridor_start
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.scenario import FixedScenarioSpec, RandomObstaclesSpec, RandomScenarioSpec

N = 9


def spec(**generator) -> RandomScenarioSpec:  # type: ignore[no-untyped-def]
    return RandomScenarioSpec(kind="random", generator=RandomObstaclesSpec(**generator))


def test_same_seed_same_scenarios() -> None:
    a = random_scenarios(spec(), 20, seed=0, num_agents=N)
    b = random_scenarios(spec(), 20, seed=0, num_agents=N)
    assert [x.model_dump() for x in a] == [y.model_dump() for y in b]
    assert a[3].model_dump()["obstacles"] == random_scenario(spec(), 3, N).model_dump()["obstacles"]
    c = random_scenarios(spec(), 20, seed=1, num_agents=N)
    assert c[0].model_dump()["obstacles"] == a[1].model_dump()["obstacles"]  # scenario i is episode seed seed + i
    assert a[0].model_dump()["obstacles"] != a[1].model_dump()["obstacles"]


def test_the_hash_is_pinned() -> None:
    # the stream must not change between versions or machines: `--random 100 --seed 0` is a fixed set
    assert seed_key(0) == 3810883178 and seed_key(2**40 + 3) == 1637550471
    assert mix32(0) == 0 and mix32(1) == 0x31251BA7
    assert CounterStream(0, 3).draw(3).tolist() == pytest.approx([0.95270807, 0.08237964, 0.34519851])
    assert int(combine(seed_key(torch.tensor([5])), 7)[0]) == combine(seed_key(5), 7)
    assert float(uniform(np.int64(combine(5, 2)))) == uniform(combine(5, 2))


@pytest.mark.parametrize("seed", range(0, 200, 7))
def test_layouts_respect_the_generator(seed: int) -> None:
    s = spec()
    gen = s.generator
    obstacles = random_obstacles(s, seed, N)
    assert gen.count_min <= len(obstacles) <= gen.count_max
    start = corridor_start(s, N)
    seg = np.asarray(s.goal) - start
    length = np.linalg.norm(seg)
    at_zero = ObstacleLayout.from_specs([obstacles], len(obstacles)).position_at(0.0)[0]
    for k, ob in enumerate(obstacles):
        c = np.asarray(ob.position) - start
        frac = float(c @ seg) / length**2
        lateral = np.linalg.norm(c - frac * seg)
        assert gen.corridor_start - 1e-9 <= frac <= gen.corridor_end + 1e-9
        assert lateral <= gen.lateral_max + 1e-9
        assert ob.radius == gen.radius
        assert ob.motion.kind in gen.motion_kinds
        if ob.motion.kind != "static":
            assert gen.speed_min - 1e-9 <= ob.peak_speed() <= gen.speed_max + 1e-9
        if ob.motion.kind in ("harmonic", "circular"):
            size = ob.motion.amplitude if ob.motion.kind == "harmonic" else ob.motion.radius
            assert gen.amplitude_min <= size <= gen.amplitude_max
        for j in range(k):
            assert np.linalg.norm(at_zero[k] - at_zero[j]) - 2 * gen.radius >= gen.min_gap - 1e-9


def test_every_motion_kind_is_drawn() -> None:
    kinds = {ob.motion.kind for s in random_scenarios(spec(), 60, seed=0, num_agents=N) for ob in s.obstacles}
    assert kinds == {"static", "linear", "harmonic", "circular", "random_walk"}
    only = {ob.motion.kind for s in random_scenarios(spec(motion_kinds=["circular"]), 10, 0, N) for ob in s.obstacles}
    assert only == {"circular"}


def test_counts_cover_the_range() -> None:
    counts = {len(s.obstacles) for s in random_scenarios(spec(count_min=2, count_max=3), 40, 0, N)}
    assert counts == {2, 3}
    assert all(len(s.obstacles) == 0 for s in random_scenarios(spec(count_min=0, count_max=0), 5, 0, N))


def test_random_scenarios_are_valid_fixed_scenarios() -> None:
    for s in random_scenarios(load_scenario("random"), 10, seed=0, num_agents=N):
        assert isinstance(s, FixedScenarioSpec)
        FixedScenarioSpec.model_validate(s.model_dump())


def test_the_world_flies_the_drawn_layout() -> None:
    s = load_scenario("random")
    w = World(s, load_formation("diamond-9"), 4, dtype=torch.float64)
    seeds = [0, 5, 17, 123456789012]
    w.reset(seeds)
    assert w.num_obstacles == s.generator.count_max
    for e, seed in enumerate(seeds):
        drawn = random_scenario(s, seed, N).obstacles
        mask = w.obstacle_mask[e]
        assert int(mask.sum()) == len(drawn)
        expect = ObstacleLayout.from_specs([drawn], len(drawn)).position_at(0.0)[0]
        assert np.allclose(w.obstacle_positions[e, : len(drawn)].numpy(), expect)
        assert torch.equal(w.obstacle_radius[e, len(drawn) :], torch.zeros(4 - len(drawn), dtype=torch.float64))
        assert w.scenario_of(e).obstacles == drawn
    # padding is never sensed
    for _ in range(5):
        r = w.step(torch.zeros(4, N, 3, dtype=torch.float64))
    assert r.obs.obstacle_mask.sum(-1).max() <= w.obstacle_mask.sum(-1).max()


def test_the_generator_sets_the_tries_per_obstacle() -> None:
    # four obstacles in the corridor rarely fit at the first draw each; the default tries always place them
    assert RandomObstaclesSpec().max_tries == 100
    seeds = range(12)
    placed = [len(random_obstacles(spec(count_min=4, count_max=4), seed, N)) for seed in seeds]
    first_draws = spec(count_min=4, count_max=4, max_tries=1)
    placed_once = [len(random_obstacles(first_draws, seed, N)) for seed in seeds]
    assert placed == [4] * 12 and min(placed_once) < 4
    w = World(first_draws, load_formation("diamond-9"), len(seeds))
    w.reset(list(seeds))
    assert w.obstacle_mask.sum(-1).tolist() == placed_once


def test_empty_random_scenario_world() -> None:
    w = World(spec(count_min=0, count_max=0), load_formation("diamond-9"), 2)
    obs = w.reset([0, 1])
    assert w.num_obstacles == 0 and not obs.obstacle_mask.any()
    w.step(torch.ones(2, N, 3))
    assert torch.isnan(w.finished_metrics(torch.ones(2, dtype=torch.bool))["min_clearance_m"]).all()


def test_bench_reports_throughput() -> None:
    r = bench_env(8, 5, 3, "cpu", scenario="s3", warmup=1)
    assert r["num_envs"] == 8 and r["num_agents"] == 5 and r["steps"] == 3
    assert r["agent_steps_per_s"] == pytest.approx(r["env_steps_per_s"] * 5)
    assert r["agent_steps_per_s"] > 0
