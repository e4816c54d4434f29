"""The value-decomposition learners: mixers, TD(λ) double-Q targets, ε-greedy, ROMA's losses, padding, state."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from pydantic import TypeAdapter

from ldectl.algos.registry import build_algorithm, build_algorithm_policy
from ldectl.algos.value_decomposition import SequenceBatch, ValueDecomposition, greedy_values, lambda_returns
from ldectl.nn.mixers import QMixer, VDNMixer
from ldectl.sim import World
from ldectl.sim.state import DRONE_STATE_DIM, OBSTACLE_STATE_DIM, GlobalState, global_state
from ldectl.sim.types import Observation
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.experiment import AlgorithmSpec
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, ObservationSpec
from ldectl.specs.valuebased import QmixSpec
from ldectl.store.state_tensors import join_state, split_state
from ldectl.training.valuebased import EpsilonSchedule

N, K, M = 4, 3, 2
DRONE = DroneSpec()
DT = EpisodeSpec().dt
OBSERVATION = ObservationSpec(max_neighbours=K, max_obstacles=M)
SMALL = {"embed_dim": 16, "gat_layers": 1, "gat_heads": 2, "utility_hidden": [16], "batch_size": 6, "sequence_length": 3}
MIXING = {"mixing_embed_dim": 8, "hypernet_embed": 16, "state_embed": 8}

pytestmark = pytest.mark.usefixtures("one_thread")


def spec(kind: str, **overrides: object) -> AlgorithmSpec:
    fields = dict(SMALL, kind=kind, **(MIXING if kind != "vdn" else {}), **overrides)
    return TypeAdapter(AlgorithmSpec).validate_python(fields)


def learner(kind: str, seed: int = 0, **overrides: object) -> ValueDecomposition:
    return build_algorithm(spec(kind, **overrides), DRONE, OBSERVATION, N, "cpu", seed=seed, dt=DT)  # type: ignore[return-value]


def random_obs(rows: int, g: torch.Generator, n: int = N) -> Observation:
    neighbour_mask = torch.rand(rows, n, K, generator=g) < 0.6
    obstacle_mask = torch.rand(rows, n, M, generator=g) < 0.5
    return Observation(
        self_features=torch.randn(rows, n, 12, generator=g),
        neighbours=torch.randn(rows, n, K, 6, generator=g) * neighbour_mask.unsqueeze(-1),
        neighbour_mask=neighbour_mask,
        obstacles=torch.randn(rows, n, M, 7, generator=g) * obstacle_mask.unsqueeze(-1),
        obstacle_mask=obstacle_mask,
    )


def random_state(rows: int, g: torch.Generator, n: int = N) -> GlobalState:
    return GlobalState(
        drones=torch.randn(rows, n, DRONE_STATE_DIM, generator=g),
        obstacles=torch.randn(rows, M, OBSTACLE_STATE_DIM, generator=g),
        obstacle_mask=torch.rand(rows, M, generator=g) < 0.5,
    )


def random_batch(seed: int = 0, sequences: int = 2, length: int = 3, actions: int = 53) -> SequenceBatch:
    g = torch.Generator().manual_seed(seed)
    rows = sequences * length
    return SequenceBatch(
        obs=random_obs(rows, g), next_obs=random_obs(rows, g), state=random_state(rows, g), next_state=random_state(rows, g),
        actions=torch.randint(0, actions, (rows, N), generator=g),
        previous_actions=torch.randint(0, actions + 1, (rows, N), generator=g),
        rewards=torch.randn(rows, N, generator=g), terminated=torch.rand(rows, generator=g) < 0.2,
        ended=torch.rand(rows, generator=g) < 0.4, agent_mask=torch.ones(rows, N, dtype=torch.bool), sequence_length=length,
    )


# -- mixers ----------------------------------------------------------------------


def test_qmix_mixer_is_monotonic_in_every_utility():
    torch.manual_seed(0)
    mixer = QMixer(8, 16, 8)
    g = torch.Generator().manual_seed(1)
    q = (3.0 * torch.randn(64, N, generator=g)).requires_grad_(True)
    mask = torch.ones(64, N, dtype=torch.bool)
    mixer(q, random_state(64, g), mask).sum().backward()
    assert q.grad is not None
    assert (q.grad >= 0.0).all()
    assert (q.grad > 0.0).float().mean() > 0.5  # not monotonic by being flat


def test_vdn_is_the_sum_of_the_real_drones_utilities():
    q = torch.tensor([[1.0, -2.0, 4.0, 8.0], [0.5, 0.5, 0.5, 0.5]])
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    assert VDNMixer()(q, None, mask).tolist() == [3.0, 2.0]


def test_mixer_ignores_padded_drones_and_their_state_rows():
    torch.manual_seed(0)
    mixer = QMixer(8, 16, 8)
    g = torch.Generator().manual_seed(2)
    q, state = torch.randn(16, N, generator=g), random_state(16, g)
    mask = torch.tensor([True, True, False, False]).expand(16, N)
    other_q = q.clone()
    other_q[:, 2:] = 1e3
    drones = state.drones.clone()
    drones[:, 2:] = float("nan")
    other = GlobalState(drones=drones, obstacles=state.obstacles, obstacle_mask=state.obstacle_mask)
    torch.testing.assert_close(mixer(q, state, mask), mixer(other_q, other, mask), rtol=0, atol=0)
    # and the two real drones alone, without padding, give the same value
    torch.testing.assert_close(mixer(q[:, :2], state.map(lambda t: t[:, :2] if t.dim() == 3 and t.shape[1] == N else t),
                                     mask[:, :2]), mixer(q, state, mask))


# -- targets ---------------------------------------------------------------------


def test_lambda_returns_by_hand():
    rewards = torch.tensor([[3.0, 1.0]])
    values = torch.tensor([[29.0, 7.0]])
    no = torch.zeros(1, 2, dtype=torch.bool)
    g = lambda_returns(rewards, no, no, values, 0.9, 0.5)
    # G1 = 1 + 0.9·7 = 7.3;  G0 = 3 + 0.9·(0.5·29 + 0.5·7.3) = 19.335
    torch.testing.assert_close(g, torch.tensor([[19.335, 7.3]]))
    first = torch.tensor([[True, False]])
    torch.testing.assert_close(lambda_returns(rewards, first, first, values, 0.9, 0.5), torch.tensor([[3.0, 7.3]]))
    # a truncation at t = 0 bootstraps from v′_0 and does not chain into the next episode
    torch.testing.assert_close(lambda_returns(rewards, no, first, values, 0.9, 0.5), torch.tensor([[29.1, 7.3]]))
    # λ = 0 is one-step Q-learning
    torch.testing.assert_close(lambda_returns(rewards, no, no, values, 0.9, 0.0), torch.tensor([[29.1, 7.3]]))


def test_double_q_targets_of_vdn_by_hand(monkeypatch):
    algo = learner("vdn", gamma=0.9, td_lambda=0.5, shaping={"far_gain": 0.0, "near_gain": 0.0})
    online = torch.tensor([[[1.0, 5.0, 2.0], [0.0, 0.0, 3.0]], [[4.0, 0.0, 0.0], [0.0, 2.0, 1.0]]])  # argmax 1, 2 | 0, 1
    target = torch.tensor([[[10.0, 20.0, 30.0], [7.0, 8.0, 9.0]], [[1.0, 2.0, 3.0], [5.0, 6.0, 4.0]]])
    batch = random_batch(sequences=1, length=2)
    batch = replace(batch, agent_mask=torch.tensor([[True, True, False, False]] * 2),
                         rewards=torch.tensor([[1.0, 2.0, 9.0, 9.0], [0.5, 0.5, 9.0, 9.0]]),
                         terminated=torch.zeros(2, dtype=torch.bool), ended=torch.zeros(2, dtype=torch.bool))
    # two real drones with the utilities above, two padded ones
    wide = lambda t: torch.cat([t, torch.zeros(2, 2, 3)], dim=1)  # noqa: E731
    monkeypatch.setattr(algo, "online_next_utilities", lambda obs, g: wide(online))
    monkeypatch.setattr(algo, "target_next_utilities", lambda obs, g: wide(target))
    # double Q: v′ = 20 + 9 = 29, 1 + 6 = 7; r = 3, 1 → G = 19.335, 7.3
    torch.testing.assert_close(algo.targets(batch), torch.tensor([19.335, 7.3]))
    algo.double_q = False  # the target's own max: v′ = 30 + 9 = 39, 3 + 6 = 9
    torch.testing.assert_close(algo.targets(batch), torch.tensor([3 + 0.9 * (0.5 * 39 + 0.5 * 9.1), 9.1]))
    assert greedy_values(online, target, True).tolist() == [[20.0, 9.0], [1.0, 6.0]]


@pytest.mark.parametrize("kind", ["qmix", "roma"])
def test_reusing_the_online_pass_for_the_next_argmax_gives_the_same_targets(kind):
    algo = learner(kind)
    batch = random_batch(seed=3)
    # make o′_t = o_{t+1} inside each sequence wherever the episode went on, as the replay stores it
    s, length = batch.num_sequences, batch.sequence_length
    follow = (~batch.ended.view(s, length))[:, :-1].reshape(-1)
    rows = torch.arange(s * length).view(s, length)
    here, there = rows[:, :-1].reshape(-1)[follow], rows[:, 1:].reshape(-1)[follow]
    next_obs = batch.next_obs.map(lambda t: t.clone())
    for name, tensor in next_obs.tensors().items():
        tensor[here] = batch.obs.tensors()[name][there]
    batch = replace(batch, next_obs=next_obs)
    if kind == "roma":
        # the two paths draw different role noise; compare them under the role means
        algo.online_next_utilities = lambda obs, g: algo.policy.utilities(obs)  # type: ignore[method-assign]
        algo.target_next_utilities = lambda obs, g: algo.target_utility(obs)  # type: ignore[method-assign]
    with torch.no_grad():
        online = algo.policy.utilities(batch.obs)
    torch.testing.assert_close(algo.targets(batch, online=online), algo.targets(batch))


# -- exploration -----------------------------------------------------------------


def test_epsilon_falls_linearly_over_frames_then_holds():
    schedule = EpsilonSchedule(1.0, 0.05, 100)
    assert [schedule.value(f) for f in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.525, 0.05, 0.05])
    assert EpsilonSchedule.from_spec(QmixSpec()).anneal_frames == QmixSpec().epsilon_anneal_frames


def test_epsilon_greedy_picks_greedy_or_uniform_actions():
    algo = learner("qmix")
    obs = random_obs(200, torch.Generator().manual_seed(4))
    greedy = algo.policy.greedy(obs)
    assert torch.equal(algo.choose(obs, 0.0, torch.Generator().manual_seed(0)), greedy)
    drawn = algo.choose(obs, 1.0, torch.Generator().manual_seed(0))
    assert drawn.unique().numel() > 40 and (drawn != greedy).float().mean() > 0.9  # 53 actions, uniform
    half = algo.choose(obs, 0.5, torch.Generator().manual_seed(0))
    assert 0.4 < (half == greedy).float().mean() < 0.65  # greedy, or uniform (1/53 of which is greedy too)
    velocities = algo.act(obs)
    assert velocities.shape == (200, N, 3) and velocities.norm(dim=-1).max() <= DRONE.v_max + 1e-5


# -- ROMA and padding ------------------------------------------------------------


def test_roma_losses_are_finite_with_all_but_one_drone_masked():
    algo = learner("roma")
    batch = random_batch(seed=5)
    batch = replace(batch, agent_mask=torch.tensor([True, False, False, False]).expand(6, N).clone())
    stats = algo.update(batch)
    assert all(math.isfinite(v) for v in stats.values()), stats
    assert {"identifiability_loss", "specialisation_loss", "role_var", "role_mi", "role_dissimilarity"} <= set(stats)
    assert stats["loss"] > stats["td_loss"]  # the role losses are added
    assert all(torch.isfinite(p).all() for p in algo.utility.parameters())


@pytest.mark.parametrize("kind", ["qmix", "vdn", "roma"])
def test_padded_drones_change_neither_q_tot_nor_the_losses(kind):
    batch = random_batch(seed=6)
    mask = torch.tensor([True, True, False, False]).expand(6, N).clone()
    batch = replace(batch, agent_mask=mask)
    g = torch.Generator().manual_seed(7)
    garbage = random_obs(6, g)
    obs = batch.obs.map(lambda t: t.clone())
    for name, tensor in obs.tensors().items():
        tensor[:, 2:] = garbage.tensors()[name][:, 2:]
    drones = batch.state.drones.clone()
    drones[:, 2:] = 1e3
    other = replace(
        batch, obs=obs, state=replace(batch.state, drones=drones), actions=batch.actions.flip(-1) * 0 + 7,
        previous_actions=torch.zeros_like(batch.previous_actions), rewards=batch.rewards * 0 + 5.0,
    )
    other.actions[:, :2] = batch.actions[:, :2]
    other.previous_actions[:, :2] = batch.previous_actions[:, :2]
    other.rewards[:, :2] = batch.rewards[:, :2]
    a, b = learner(kind), learner(kind)
    first, second = a.update(batch), b.update(other)
    assert first == second
    for p, q in zip(a.utility.parameters(), b.utility.parameters(), strict=True):  # the same step, too
        torch.testing.assert_close(p, q, rtol=0, atol=1e-6)


# -- rewards, state, policy --------------------------------------------------------


def test_common_reward_is_the_global_term_once_plus_every_drones_own_terms():
    scenario, formation = load_scenario("s1"), load_formation("diamond-9")
    world = World(scenario, formation, 2)
    world.reset([0, 1])
    step = world.step(torch.full((2, 9, 3), 3.0))
    shares = learner("qmix").rewards_for(step)
    own = sum(t for name, t in step.terms.items() if name != "global")
    torch.testing.assert_close(shares.sum(-1), step.terms["global"][:, 0] + own.sum(-1))


def test_global_state_rows_by_hand():
    scenario = load_scenario("s1").model_copy(update={"name": "one"})
    formation = load_formation("line-5")
    world = World(scenario, formation, 1)
    world.reset([3])
    state = global_state(world)
    pos, slots = world.positions[0], world.slot_targets[0]
    low, high = torch.tensor(scenario.airspace.low), torch.tensor(scenario.airspace.high)
    assert state.drones.shape == (1, 5, DRONE_STATE_DIM) and state.obstacles.shape == (1, 1, OBSTACLE_STATE_DIM)
    torch.testing.assert_close(state.drones[0, :, :3], 2 * (pos - low) / (high - low) - 1)
    offset = (slots - pos) / scenario.observation.position_scale
    torch.testing.assert_close(state.drones[0, :, 9], torch.log1p(offset.norm(dim=-1)))
    gaps = torch.cdist(pos, pos) + torch.diag(torch.full((5,), float("inf")))
    torch.testing.assert_close(state.drones[0, :, 10], (gaps.amin(-1) / 10.0).clamp(0, 1))
    assert state.drones[0, :, 12].tolist() == [0.0] * 5  # t = 0
    ob = scenario.obstacles[0]
    torch.testing.assert_close(state.obstacles[0, 0, 6], torch.tensor(ob.radius / 10.0))
    world.step(torch.zeros(1, 5, 3))
    assert global_state(world).drones[0, 0, 12].item() == pytest.approx(1 / world.max_steps)


@pytest.mark.parametrize("kind", ["qmix", "vdn", "roma"])
def test_state_round_trip_gives_a_bit_identical_next_update(kind):
    a = learner(kind, seed=1)
    a.update(random_batch(seed=1))
    tensors, skeleton = split_state(a.state_dict(), "algo")
    b = learner(kind, seed=2)
    b.load_state_dict(join_state({k: v.clone() for k, v in tensors.items()}, skeleton))
    assert a.update(random_batch(seed=2)) == b.update(random_batch(seed=2))
    for p, q in zip(a.params, b.params, strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="networks"):
        learner("qmix").load_state_dict(learner("roma").state_dict())


@pytest.mark.parametrize("kind", ["qmix", "roma"])
def test_greedy_policy_restores_from_its_state_and_flies_any_swarm_size(kind):
    algo = learner(kind, seed=3)
    policy = build_algorithm_policy(spec(kind), DRONE, OBSERVATION)
    policy.load_state_dict(algo.policy.state_dict(), strict=True)
    obs = random_obs(5, torch.Generator().manual_seed(8), n=12)
    commands = policy(obs)
    assert commands.shape == (5, 12, 3)
    torch.testing.assert_close(commands, algo.policy(obs))
    speeds = set(commands.norm(dim=-1).flatten().round(decimals=4).tolist())
    assert speeds <= {0.0, 2.0, 10.0}


def test_hard_target_copy_every_interval():
    algo = learner("qmix", target_update_interval=2)
    before = [p.clone() for p in algo.target_utility.parameters()]
    algo.update(random_batch(seed=1))
    assert all(torch.equal(p, q) for p, q in zip(before, algo.target_utility.parameters(), strict=True))
    algo.update(random_batch(seed=2))
    for p, q in zip(algo.utility.parameters(), algo.target_utility.parameters(), strict=True):
        assert torch.equal(p, q)


def test_the_docs_defaults_table_matches_the_models():
    import importlib.util
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    loader = importlib.util.spec_from_file_location("gen_value_defaults", root / "scripts" / "gen_value_defaults.py")
    module = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(module)
    page = (root / "docs" / "value-based.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- value-defaults:start -->\n(.*?)<!-- value-defaults:end -->", page, re.S)
    assert found, "docs/value-based.md lost its value-defaults markers"
    assert found.group(1) == module.value_defaults_table(), "regenerate: python scripts/gen_value_defaults.py --write"


def test_action_lookahead_gives_each_commands_own_features_and_keeps_its_time_step():
    from ldectl.nn.critics import neighbour_lookahead, slot_lookahead

    algo = learner("qmix", seed=4)
    lookahead = algo.utility.lookahead
    assert lookahead is not None and lookahead.parts == ("progress", "slot", "neighbours") and lookahead.dims == 9
    obs = random_obs(3, torch.Generator().manual_seed(9))
    features = lookahead(obs)
    table = algo.policy.table
    assert features.shape == (3, N, table.shape[0], 9)
    # progress: 0 for hover; a 10 m/s step straight at a slot 50 m away gains its whole length, 1 m
    assert features[..., 0, 0].abs().max() == 0.0
    far = replace(obs, self_features=torch.zeros(3, N, 12).index_fill_(-1, torch.tensor([3]), 5.0))  # slot 50 m along +x
    toward = int(table[:, 0].argmax())  # the +x command at 10 m/s
    assert lookahead(far)[0, 0, toward, 0].item() == pytest.approx(1.0, abs=1e-5)
    assert lookahead(far)[0, 0, :, 0].max().item() == pytest.approx(1.0, abs=1e-5)
    for u in (0, 7, 30):
        command = table[u].expand(3, N, 3)
        torch.testing.assert_close(features[:, :, u, 1:5], slot_lookahead(obs.self_features, command, dt=DT,
                                                                            position_scale=10.0, fine_gain=10.0))
        torch.testing.assert_close(features[:, :, u, 5:], neighbour_lookahead(
            obs.neighbours, obs.neighbour_mask, command, dt=DT, position_scale=10.0, velocity_scale=10.0,
            reach=2.0 * DRONE.safe_distance))
    # a policy restored for evaluation takes the training time step from the checkpoint, not a default
    trained = build_algorithm(spec("qmix"), DRONE, OBSERVATION, N, "cpu", seed=4, dt=0.05)
    policy = build_algorithm_policy(spec("qmix"), DRONE, OBSERVATION)
    policy.load_state_dict(trained.policy.state_dict(), strict=True)
    assert float(policy.utilities.lookahead.dt) == 0.05
    torch.testing.assert_close(policy(obs), trained.policy(obs))
