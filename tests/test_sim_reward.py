"""The reward of docs/task.md#reward term by term, with hand-computed values, and the ablation presets."""

from __future__ import annotations

import math

import pytest
import torch

from ldectl.sim import World
from ldectl.specs.formation import PointsFormation
from ldectl.specs.obstacles import ObstacleSpec
from ldectl.specs.scenario import REWARD_PRESETS, REWARD_TERMS, EpisodeSpec, FixedScenarioSpec, RewardSpec, SpawnSpec

F64 = torch.float64


def world(n: int = 1, spacing: float = 3.0, obstacles=(), goal=(100.0, 100.0, 100.0), formation=None, **fields) -> World:  # type: ignore[no-untyped-def]
    scenario = FixedScenarioSpec(
        episode=EpisodeSpec(dt=0.25),
        spawn=SpawnSpec(jitter=0.0, spacing=spacing),
        goal=goal,
        obstacles=[ObstacleSpec(position=p, radius=r) for p, r in obstacles],
        **fields,
    )
    formation = formation or PointsFormation(kind="points", points=[(4.0 * k, 0.0, 0.0) for k in range(n)])
    w = World(scenario, formation, 1, dtype=F64)
    w.reset([0])
    return w


def hover(w: World):  # type: ignore[no-untyped-def]
    return w.step(torch.zeros(1, w.num_agents, 3, dtype=F64))


def test_global_term_starts_at_minus_w_g_and_follows_the_mean_distance() -> None:
    w = world(2)
    r = hover(w)
    assert r.terms["global"][0].tolist() == pytest.approx([-0.6, -0.6])
    d0 = torch.linalg.vector_norm(w.slot_targets - w.positions, dim=-1).mean().item()
    to_slot = w.slot_targets - w.positions
    step = to_slot / to_slot.norm(dim=-1, keepdim=True) * 4.0  # 1 m closer each
    r = w.step(step)
    assert r.terms["global"][0].tolist() == pytest.approx([-0.6 * (d0 - 1.0) / d0] * 2)


def test_global_term_with_a_fixed_length_scale() -> None:
    w = world(1, reward=RewardSpec(length_scale=50.0))
    d = torch.linalg.vector_norm(w.slot_targets - w.positions).item()
    assert hover(w).terms["global"][0, 0].item() == pytest.approx(-0.6 * d / 50.0)


def test_collision_term_inside_d_safe_only() -> None:
    assert hover(world(2, spacing=1.5)).terms["collision"][0].tolist() == [-1.6, -1.6]  # w_c · C_c = 0.8 · 2
    assert hover(world(2, spacing=2.0)).terms["collision"][0].tolist() == [0.0, 0.0]  # not closer than 2.0 m
    # three drones on a 2-column grid: each has a neighbour 1.5 m away (the diagonal pair is 2.12 m apart)
    assert hover(world(3, spacing=1.5)).terms["collision"][0].tolist() == [-1.6, -1.6, -1.6]


def test_obstacle_term_is_a_gaussian_of_the_surface_distance() -> None:
    # surface 2 m from the drone at (1, 1, 1); σ = 2: −w_o · C_o · exp(−4 / 8)
    r = hover(world(1, obstacles=[((8.0, 1.0, 1.0), 5.0)]))
    assert r.terms["obstacle"][0, 0].item() == pytest.approx(-1.4 * math.exp(-0.5))
    # two sensed obstacles add up; one beyond r_sense (surface 10.5 m) does not count
    r = hover(world(1, obstacles=[((8.0, 1.0, 1.0), 5.0), ((1.0, 11.0, 1.0), 6.0), ((1.0, 1.0, 17.5), 6.0)]))
    assert r.terms["obstacle"][0, 0].item() == pytest.approx(-1.4 * (math.exp(-0.5) + math.exp(-16 / 8)))
    sigma = world(1, obstacles=[((8.0, 1.0, 1.0), 5.0)], reward=RewardSpec(obstacle_sigma=0.8))
    assert hover(sigma).terms["obstacle"][0, 0].item() == pytest.approx(-1.4 * math.exp(-4 / (2 * 0.64)))


def test_obstacle_term_at_full_strength_inside_the_sphere() -> None:
    w = world(1, obstacles=[((8.0, 1.0, 1.0), 5.0)])
    r = w.step(torch.tensor([[[12.0, 0.0, 0.0]]], dtype=F64))  # x = 4: 1 m inside the sphere
    assert r.terms["obstacle"][0, 0].item() == pytest.approx(-1.4)


def test_boundary_term_outside_the_airspace() -> None:
    w = world(1)
    r = w.step(torch.tensor([[[0.0, 0.0, -4.0]]], dtype=F64))  # z = 0: on the wall, still inside
    assert r.terms["boundary"][0, 0].item() == 0.0
    r = w.step(torch.tensor([[[0.0, 0.0, -1.0]]], dtype=F64))  # z = −0.25
    assert r.terms["boundary"][0, 0].item() == pytest.approx(-0.6)  # w_b · C_b = 0.3 · 2


def test_arrival_term_within_epsilon() -> None:
    # one drone spawned on its slot: arrival every step; L falls back to 1 m so r_global = 0
    w = world(1, goal=(1.0, 1.0, 1.0))
    r = hover(w)
    assert r.terms["arrival"][0, 0].item() == 1.0
    assert r.terms["global"][0, 0].item() == 0.0
    r = w.step(torch.tensor([[[1.0, 0.0, 0.0]]], dtype=F64))  # 0.25 m off: still within ε = 0.3
    assert r.terms["arrival"][0, 0].item() == 1.0
    assert r.terms["global"][0, 0].item() == pytest.approx(-0.6 * 0.25)
    r = w.step(torch.tensor([[[0.25, 0.0, 0.0]]], dtype=F64))  # 0.3125 m off
    assert r.terms["arrival"][0, 0].item() == 0.0


def every_term_world(reward: RewardSpec) -> World:
    """Two drones spawned on their slots 1.5 m apart near a sphere; drone 1 then drops out of Ω."""
    formation = PointsFormation(kind="points", points=[(0.0, 0.0, 0.0), (1.5, 0.0, 0.0)])
    return world(2, spacing=1.5, goal=(1.75, 1.0, 1.0), formation=formation, obstacles=[((1.0, 9.0, 1.0), 5.0)], reward=reward)


def every_term_step(w: World):  # type: ignore[no-untyped-def]
    return w.step(torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, -5.0]]], dtype=F64))  # drone 1 to z = −0.25


def test_every_term_by_hand() -> None:
    r = every_term_step(every_term_world(RewardSpec()))
    t = {k: v[0].tolist() for k, v in r.terms.items()}
    assert t["global"] == pytest.approx([-0.6 * 1.25 / 2] * 2)  # mean slot distance (0 + 1.25)/2, L = 1 m
    assert t["collision"] == [-1.6, -1.6]  # 1.95 m apart
    d1 = math.sqrt(1.5**2 + 8.0**2 + 1.25**2) - 5.0  # drone 1 at (2.5, 1, −0.25) to the sphere at (1, 9, 1)
    assert t["obstacle"] == pytest.approx([-1.4 * math.exp(-9 / 8), -1.4 * math.exp(-(d1**2) / 8)])
    assert t["boundary"] == [0.0, pytest.approx(-0.6)]
    assert t["arrival"] == [1.0, 0.0]
    assert r.reward[0].tolist() == pytest.approx([sum(v[0] for v in t.values()), sum(v[1] for v in t.values())])
    assert r.team_reward[0].item() == pytest.approx(r.reward[0].mean().item())


def test_credit_reward_gives_each_drone_its_own_share_of_the_global_term() -> None:
    r = every_term_step(every_term_world(RewardSpec()))
    # drone 0 sits on its slot, drone 1 is 1.25 m off it; L = 1 m: own shares 0 and −0.6·1.25
    own = [0.0, -0.6 * 1.25]
    expected = [r.reward[0, i].item() - r.terms["global"][0, i].item() + own[i] for i in range(2)]
    assert r.credit_reward[0].tolist() == pytest.approx(expected)
    assert r.credit_reward[0].sum().item() == pytest.approx(r.reward[0].sum().item())  # the same total


def test_credit_reward_is_the_reward_without_a_global_term() -> None:
    r = every_term_step(every_term_world(RewardSpec(terms=["collision", "arrival"])))
    assert torch.equal(r.credit_reward, r.reward)


@pytest.mark.parametrize("preset", sorted(REWARD_PRESETS))
def test_presets_switch_exactly_their_terms(preset: str) -> None:
    full = every_term_step(every_term_world(RewardSpec(preset="A"))).terms
    r = every_term_step(every_term_world(RewardSpec(preset=preset)))
    for name in REWARD_TERMS:
        if name in REWARD_PRESETS[preset]:
            assert torch.equal(r.terms[name], full[name]), name
            assert r.terms[name].abs().sum() > 0, name
        else:
            assert r.terms[name].abs().max().item() == 0.0, name
    assert torch.allclose(r.reward, sum(r.terms.values()))


def test_explicit_term_set() -> None:
    r = every_term_step(every_term_world(RewardSpec(preset=None, terms=["obstacle", "arrival"])))
    assert [n for n in REWARD_TERMS if r.terms[n].abs().sum() > 0] == ["obstacle", "arrival"]


def test_weights_and_constants_come_from_the_spec() -> None:
    spec = RewardSpec(w_collision=0.5, collision_penalty=3.0, w_arrival=2.0, arrival_reward=0.25)
    r = every_term_step(every_term_world(spec))
    assert r.terms["collision"][0].tolist() == [-1.5, -1.5]
    assert r.terms["arrival"][0].tolist() == [0.5, 0.0]
