"""Observations (docs/task.md#sensing-and-observations): sensing membership at the radius, obstacles by surface, scaling, order, masks."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ldectl.sim import World
from ldectl.sim.observe import nearest_first
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.formation import PointsFormation
from ldectl.specs.obstacles import ObstacleSpec
from ldectl.specs.scenario import EpisodeSpec, FixedScenarioSpec, ObservationSpec, SpawnSpec

F64 = torch.float64


def row_of(n: int) -> PointsFormation:
    return PointsFormation(kind="points", points=[(4.0 * k, 0.0, 0.0) for k in range(n)])


def spawned(n: int, spacing: float, obstacles: list[ObstacleSpec] | None = None, **fields) -> World:  # type: ignore[no-untyped-def]
    """n drones spawned on a line along x at (1 + k·spacing, 1, 1) (grid with one row when n ≤ 2... see below)."""
    scenario = FixedScenarioSpec(
        episode=EpisodeSpec(dt=0.25),
        spawn=SpawnSpec(jitter=0.0, spacing=spacing),
        goal=(100.0, 100.0, 100.0),
        obstacles=obstacles or [],
        **fields,
    )
    w = World(scenario, row_of(n), 1, dtype=F64)
    w.reset([0])
    return w


def test_neighbour_exactly_at_the_radius_is_sensed() -> None:
    w = spawned(2, 10.0)  # drones at x = 1 and x = 11: exactly r_sense apart
    obs = w.observe()
    assert obs.neighbour_mask[0, :, 0].tolist() == [True, True]
    assert obs.neighbours[0, 0, 0].tolist() == pytest.approx([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert obs.neighbours[0, 1, 0].tolist() == pytest.approx([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not obs.neighbour_mask[0, :, 1:].any()


def test_neighbour_just_beyond_the_radius_is_not() -> None:
    w = spawned(2, 10.0 + 1e-6)
    obs = w.observe()
    assert not obs.neighbour_mask.any()
    assert obs.neighbours.abs().max().item() == 0.0


def test_obstacle_sensed_by_its_surface() -> None:
    # centre 15 m away, radius 5: surface exactly at r_sense = 10 (the centre rule would miss it)
    w = spawned(1, 3.0, [ObstacleSpec(position=(16.0, 1.0, 1.0))])
    obs = w.observe()
    assert obs.obstacle_mask[0, 0].tolist() == [True, False, False, False]
    assert obs.obstacles[0, 0, 0].tolist() == pytest.approx([1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    w = spawned(1, 3.0, [ObstacleSpec(position=(16.0 + 1e-6, 1.0, 1.0))])
    assert not w.observe().obstacle_mask.any()


def test_obstacle_features_carry_velocity_and_radius() -> None:
    ob = ObstacleSpec(position=(9.0, 1.0, 1.0), radius=3.0, motion={"kind": "linear", "velocity": (0.0, 2.0, 0.0)})
    w = spawned(1, 3.0, [ob])
    obs = w.observe()
    # p_k − p_i = (8, 0, 0) / 10, v_k = (0, 2, 0) / 10, r_k = 3 / 10
    assert obs.obstacles[0, 0, 0].tolist() == pytest.approx([0.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.3])


def test_self_features() -> None:
    w = spawned(1, 3.0)
    w.step(torch.tensor([[[4.0, 0.0, 2.0]]], dtype=F64))  # p = (2, 1, 1.5)
    f = w.observe().self_features[0, 0]
    slot = w.slot_targets[0, 0]
    p = torch.tensor([2.0, 1.0, 1.5], dtype=F64)
    assert f[0:3].tolist() == pytest.approx([0.4, 0.0, 0.2])
    assert f[3:6].tolist() == pytest.approx(((slot - p) / 10).tolist())
    assert f[6:9].tolist() == pytest.approx([9.8, 9.9, 9.85])  # goal (100, 100, 100)
    assert f[9:12].tolist() == pytest.approx((p / 75 - 1).tolist())  # Ω = [0, 150]³ mapped to [−1, 1]


def test_scales_come_from_the_spec() -> None:
    w = spawned(2, 4.0, observation=ObservationSpec(position_scale=2.0, velocity_scale=5.0))
    w.step(torch.tensor([[[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]]], dtype=F64))
    nb = w.observe().neighbours[0, 0, 0]
    assert nb.tolist() == pytest.approx([2.0, 0.5, 0.0, 0.0, 0.8, 0.0])  # (4, 1, 0)/2, (0, 4, 0)/5


def test_k_nearest_in_order_and_padding() -> None:
    # 5 drones on a line 2 m apart; K = 2: drone 0 sees drones 1 then 2
    w = spawned(5, 2.0, observation=ObservationSpec(max_neighbours=2))
    # the 5-drone spawn grid has 3 columns: drones 0,1,2 on y = 1 and 3,4 on y = 3
    pos = w.positions[0]
    obs = w.observe()
    assert tuple(obs.neighbours.shape) == (1, 5, 2, 6)
    for i in range(5):
        d = torch.linalg.vector_norm(pos - pos[i], dim=-1)
        d[i] = math.inf
        order = sorted(range(5), key=lambda j: (float(d[j]), j))[:2]
        got = (obs.neighbours[0, i, :, :3] * 10 + pos[i]).tolist()
        assert [pytest.approx(pos[j].tolist()) for j in order] == got


def test_ties_go_to_the_lower_index() -> None:
    d = torch.tensor([[3.0], [1.0], [1.0], [0.5], [1.0]])
    idx, seen = nearest_first(d, torch.zeros_like(d, dtype=torch.bool), 4)
    assert idx[:, 0].tolist() == [3, 1, 2, 4]
    assert seen.all()
    idx, seen = nearest_first(d, d > 0.9, 3)
    assert idx[:, 0].tolist()[0] == 3 and seen[:, 0].tolist() == [True, False, False]


def test_more_neighbour_slots_than_drones() -> None:
    w = spawned(3, 3.0)  # K_max = 8 > N − 1 = 2
    obs = w.observe()
    assert obs.neighbour_mask[0].sum(-1).tolist() == [2, 2, 2]
    assert obs.neighbours[0, :, 2:].abs().max().item() == 0.0


def reference(world: World) -> dict[str, torch.Tensor]:
    """A slow, obvious implementation of docs/task.md#sensing-and-observations to compare against."""
    pos, vel = world.positions, world.velocities
    opos, ovel, orad, omask = world.obstacle_positions, world.obstacle_velocities, world.obstacle_radius, world.obstacle_mask
    spec = world.scenario
    r, kmax, mmax = spec.drone.sense_radius, spec.observation.max_neighbours, spec.observation.max_obstacles
    ps, vs = spec.observation.position_scale, spec.observation.velocity_scale
    b, n, _ = pos.shape
    nb = torch.zeros(b, n, kmax, 6, dtype=pos.dtype)
    nbm = torch.zeros(b, n, kmax, dtype=torch.bool)
    ob = torch.zeros(b, n, mmax, 7, dtype=pos.dtype)
    obm = torch.zeros(b, n, mmax, dtype=torch.bool)
    for e in range(b):
        for i in range(n):
            cands = []
            for j in range(n):
                d = float(torch.linalg.vector_norm(pos[e, j] - pos[e, i]))
                if j != i and d <= r:
                    cands.append((d, j))
            for s, (_, j) in enumerate(sorted(cands)[:kmax]):
                nb[e, i, s] = torch.cat([(pos[e, j] - pos[e, i]) / ps, vel[e, j] / vs])
                nbm[e, i, s] = True
            cands = []
            for k in range(opos.shape[1]):
                surface = float(torch.linalg.vector_norm(opos[e, k] - pos[e, i])) - float(orad[e, k])
                if omask[e, k] and surface <= r:
                    cands.append((surface, k))
            for s, (_, k) in enumerate(sorted(cands)[:mmax]):
                ob[e, i, s] = torch.cat([(opos[e, k] - pos[e, i]) / ps, ovel[e, k] / vs, orad[e, k : k + 1] / ps])
                obm[e, i, s] = True
    return {"neighbours": nb, "neighbour_mask": nbm, "obstacles": ob, "obstacle_mask": obm}


@pytest.mark.parametrize(("scenario", "max_neighbours", "max_obstacles"), [("s4", 8, 4), ("random", 3, 2), ("s9", 8, 1)])
def test_observation_matches_a_reference(scenario: str, max_neighbours: int, max_obstacles: int) -> None:
    spec = load_scenario(scenario).model_copy(
        update={"observation": ObservationSpec(max_neighbours=max_neighbours, max_obstacles=max_obstacles)}
    )
    # fly the swarm into the obstacle field with seeded random velocities
    w = World(spec, load_formation("diamond-9"), 3, dtype=F64)
    w.reset([0, 1, 2])
    gen = torch.Generator().manual_seed(0)
    checked = 0
    for step in range(100):
        toward = torch.tensor([30.0, 30.0, 60.0], dtype=F64) - w.positions
        a = toward / toward.norm(dim=-1, keepdim=True) * 10 + torch.randn(3, 9, 3, generator=gen, dtype=F64) * 4
        r = w.step(a)
        if step % 10 == 9:
            ref = reference(w)
            for key, value in ref.items():
                got = getattr(r.obs, key)
                assert got.shape == value.shape, key
                assert torch.allclose(got, value, atol=1e-9), (key, step)
            checked += int(ref["obstacle_mask"].sum())
    assert checked > 0  # the swarm did meet obstacles


def test_observe_equals_the_step_observation() -> None:
    w = World(load_scenario("s7"), load_formation("diamond-9"), 2)
    w.reset([0, 1])
    r = w.step(torch.ones(2, 9, 3))
    again = w.observe()
    for key, value in r.obs.tensors().items():
        assert torch.equal(value, again.tensors()[key])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 1600), min_size=2, max_size=20), st.integers(1, 8), st.integers(0, 1600))
def test_nearest_first_matches_a_stable_sort(quarters: list[int], k: int, limit_quarters: int) -> None:
    # values on a 0.25 grid: distinct values differ far beyond the key's resolution, equal ones tie exactly
    values, limit = [q / 4 for q in quarters], limit_quarters / 4
    v = torch.tensor(values, dtype=torch.float32)[:, None]
    k = min(k, len(values))
    idx, seen = nearest_first(v, v > limit, k)
    inside = sorted((x, j) for j, x in enumerate(values) if x <= limit)
    expect = [j for _, j in inside][:k]
    assert idx[: len(expect), 0].tolist() == expect
    assert seen[:, 0].tolist() == [r < len(inside) for r in range(k)]
