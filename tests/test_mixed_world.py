"""Mixed worlds: an environment padded to a larger N flies exactly as it does alone."""

from __future__ import annotations

import pytest
import torch

from ldectl.algos.registry import build_algorithm
from ldectl.sim import World
from ldectl.sim.metrics import RECORD_KEYS
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.experiment import LdeMaddpgSpec

SEEDS = [11, 12]


def _scripted(obs, action_dims: int) -> torch.Tensor:  # type: ignore[no-untyped-def]
    to_slot = obs.self_features[..., 3:6]
    away = -(obs.neighbours[..., 0, :3] * obs.neighbour_mask[..., :1])
    return (8.0 * to_slot + 3.0 * away)[..., :action_dims]


def _fly(world: World, seeds: list[int], choices: torch.Tensor | None, act, steps: int):  # type: ignore[no-untyped-def]
    """Fly ``steps`` steps; per step the observation, actions, reward, team reward; then the metrics."""
    obs = world.reset(torch.tensor(seeds), choices)
    trace = []
    for _ in range(steps):
        actions = act(obs)
        result = world.step(actions)
        trace.append((obs, actions, result.reward, result.team_reward, result.credit_reward, result.done))
        obs = result.obs
    metrics = world.finished_metrics(torch.ones(world.num_envs, dtype=torch.bool))
    return trace, metrics


def _close(a: torch.Tensor, b: torch.Tensor) -> None:
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("scenario", ["s7", "random"])
@pytest.mark.parametrize("controller", ["scripted", "lde-maddpg"])
def test_a_padded_environment_flies_as_it_does_alone(scenario: str, controller: str) -> None:
    sc = load_scenario(scenario)
    small, large = load_formation("diamond-9"), load_formation("grid-25")
    if controller == "scripted":
        act = lambda obs: _scripted(obs, sc.drone.action_dims)  # noqa: E731
    else:
        learner = build_algorithm(LdeMaddpgSpec(), sc.drone, sc.observation, 9, seed=3, dt=sc.episode.dt)
        act = lambda obs: learner.act(obs)  # noqa: E731
    alone = World(sc, small, len(SEEDS))
    mixed = World(sc, small, len(SEEDS), formations=[small, large])
    assert mixed.padded and mixed.num_agents == 25
    choices = torch.tensor([[0, 0], [0, 0]])
    steps = 60
    trace_a, metrics_a = _fly(alone, SEEDS, None, act, steps)
    trace_m, metrics_m = _fly(mixed, SEEDS, choices, act, steps)
    assert mixed.active.sum(1).tolist() == [9, 9]
    for (obs_a, act_a, r_a, team_a, credit_a, done_a), (obs_m, act_m, r_m, team_m, credit_m, done_m) in zip(
        trace_a, trace_m, strict=True
    ):
        for name, t in obs_a.tensors().items():
            _close(getattr(obs_m, name)[:, :9].to(t.dtype), t)
        _close(act_m[:, :9], act_a)
        _close(r_m[:, :9], r_a)
        _close(team_m, team_a)
        _close(credit_m[:, :9], credit_a)
        assert torch.equal(done_m, done_a)
        assert (r_m[:, 9:] == 0).all()
    for key in RECORD_KEYS:
        torch.testing.assert_close(metrics_m[key], metrics_a[key], rtol=1e-6, atol=1e-6, equal_nan=True)


def test_padded_drones_never_sense_collide_or_leave_a_mark() -> None:
    sc = load_scenario("s1")
    small, large = load_formation("diamond-9"), load_formation("circle-16")
    world = World(sc, small, 2, formations=[small, large])
    obs = world.reset(torch.tensor([1, 2]), torch.tensor([[0, 0], [1, 0]]))
    # no real drone sees a padded one, and padded drones see nothing
    assert int(obs.neighbour_mask[0].sum(-1).max()) <= 8
    assert not obs.neighbour_mask[0, 9:].any() and not obs.obstacle_mask[0, 9:].any()
    for _ in range(5):
        result = world.step(torch.randn(2, 16, 3) * 30.0)
    assert torch.equal(world.positions[0, 9:], world.slot_targets[0, 9:])  # parked: their commands are ignored
    assert (result.reward[0, 9:] == 0).all() and (result.terms["boundary"][0, 9:] == 0).all()
    assert not world.collided[0, 9:].any()
    assert world.scenario_of(1).name == "s1" and world.formation_of(1).name == "circle-16"


def test_a_scenario_mix_pads_obstacles_and_draws_each_env_its_own() -> None:
    s1, s3 = load_scenario("s1"), load_scenario("s3")
    form = load_formation("diamond-9")
    world = World(s1, form, 2, scenarios=[s1, s3])
    assert world.num_obstacles == 3 and not world.padded
    world.reset(torch.tensor([5, 6]), torch.tensor([[0, 0], [0, 1]]))
    assert world.obstacle_mask.sum(1).tolist() == [1, 3]


def test_critics_pool_the_real_drones_of_a_padded_batch_alone() -> None:
    from ldectl.nn.critics import LocalCritic, SetCritic

    torch.manual_seed(0)
    z, a = torch.randn(5, 9, 16), torch.randn(5, 9, 3)
    padded_z = torch.cat([z, torch.randn(5, 7, 16)], dim=1)
    padded_a = torch.cat([a, torch.randn(5, 7, 3)], dim=1)
    mask = torch.arange(16).expand(5, 16) < 9
    critic, local = SetCritic(16, 3, [32, 32], 10.0), LocalCritic(16, 3, [32], 10.0)
    _close(critic(padded_z, padded_a, mask=mask), critic(z, a))
    _close(local(padded_z, padded_a, mask=mask)[:, :9], local(z, a))
