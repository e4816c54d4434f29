"""The on-policy learners' parts: return estimators, policies, messages, critics, updates and state."""

from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path

import pytest
import torch
from pydantic import TypeAdapter

from ldectl.algos.coma import ComaLearner, common_reward, mixed_log_probs
from ldectl.algos.mappo import PpoLearner
from ldectl.algos.registry import ALGORITHMS, algorithm_entry, build_algorithm, build_algorithm_policy
from ldectl.algos.rollout import Rollout, gae, lambda_returns, next_values
from ldectl.algos.shaping import progress_potential
from ldectl.nn.comm import TargetedComm, hearing_mask, masked_attention
from ldectl.nn.critics import Lookahead
from ldectl.nn.policy_heads import gaussian_log_prob
from ldectl.nn.values import CounterfactualCritic, ValueNorm
from ldectl.sim.types import Observation
from ldectl.specs.experiment import AlgorithmSpec
from ldectl.specs.onpolicy import ComaSpec, MappoSpec
from ldectl.specs.scenario import REWARD_TERMS, DroneSpec, EpisodeSpec, ObservationSpec
from ldectl.store.state_tensors import join_state, split_state

K, M = 3, 2
DRONE = DroneSpec()
DT = EpisodeSpec().dt
OBSERVATION = ObservationSpec(max_neighbours=K, max_obstacles=M)
SMALL = {"embed_dim": 16, "actor_hidden": [16, 16], "critic_hidden": [16, 16], "gat_layers": 1, "gat_heads": 2}
ON_POLICY = sorted(kind for kind, entry in ALGORITHMS.items() if entry.loop == "on-policy")

pytestmark = pytest.mark.usefixtures("one_thread")


def small_spec(kind: str, **overrides: object) -> AlgorithmSpec:
    return TypeAdapter(AlgorithmSpec).validate_python({**SMALL, "kind": kind, **overrides})


def learner(kind: str, n: int = 4, seed: int = 0, **overrides: object) -> PpoLearner | ComaLearner:
    return build_algorithm(small_spec(kind, **overrides), DRONE, OBSERVATION, n, "cpu", seed=seed, dt=DT)


def random_obs(b: int, n: int, seed: int) -> Observation:
    g = torch.Generator().manual_seed(seed)
    neighbour_mask = torch.rand(b, n, K, generator=g) < 0.6
    obstacle_mask = torch.rand(b, n, M, generator=g) < 0.5
    return Observation(
        self_features=torch.randn(b, n, 12, generator=g),
        neighbours=torch.randn(b, n, K, 6, generator=g) * neighbour_mask.unsqueeze(-1),
        neighbour_mask=neighbour_mask,
        obstacles=torch.randn(b, n, M, 7, generator=g) * obstacle_mask.unsqueeze(-1),
        obstacle_mask=obstacle_mask,
    )


def fake_rollout(algo: PpoLearner | ComaLearner, t: int = 5, b: int = 3, n: int = 4, seed: int = 0) -> Rollout:
    """A rollout collected by ``algo`` itself on random observations, with one truncation and one termination."""
    g = torch.Generator().manual_seed(seed)
    obs = random_obs(t * b, n, seed)
    steps = [algo.collect(obs.map(lambda x, k=k: x[k * b:(k + 1) * b]), g, 0)[1] for k in range(t)]
    done = torch.zeros(t, b, dtype=torch.bool)
    terminated = torch.zeros(t, b, dtype=torch.bool)
    done[1, 0] = True  # truncated
    done[2, 1] = terminated[2, 1] = True
    return Rollout(
        obs=obs, data={key: torch.stack([s[key] for s in steps]) for key in steps[0]},
        rewards=torch.randn(t, b, n, generator=g), terminated=terminated, done=done,
        final_obs=random_obs(1, n, seed + 1), final_index=torch.tensor([1 * b + 0]), last_obs=random_obs(b, n, seed + 2),
    )


# ---------------------------------------------------------------------- return estimators


def test_gae_matches_a_hand_computed_case_with_a_truncation_and_a_termination() -> None:
    # env 0 is truncated after step 1 (its episode ended in a state of value 7), env 1 terminates after step 0
    rewards = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    values = torch.tensor([[0.5, 1.0], [1.5, 2.0], [2.5, 3.0]])
    done = torch.tensor([[False, True], [True, False], [False, False]])
    terminated = torch.tensor([[False, True], [False, False], [False, False]])
    following = next_values(values, torch.tensor([10.0, 20.0]), torch.tensor([7.0]), torch.tensor([2]), done)
    assert following.tolist() == [[1.5, 0.0], [7.0, 3.0], [10.0, 20.0]]
    advantages = gae(rewards, values, following, terminated, done, gamma=0.9, lam=0.5)
    # env 0: δ = 1 + .9·1.5 − .5, 3 + .9·7 − 1.5, 5 + .9·10 − 2.5; the truncation cuts the trace after step 1
    # env 1: δ = 2 − 1 (terminal), 4 + .9·3 − 2, 6 + .9·20 − 3
    expected = [[1.85 + 0.45 * 7.8, 1.0], [7.8, 4.7 + 0.45 * 21.0], [11.5, 21.0]]
    torch.testing.assert_close(advantages, torch.tensor(expected))
    returns = lambda_returns(rewards, values, following, terminated, done, gamma=0.9, lam=0.5)
    torch.testing.assert_close(returns, advantages + values)


def test_lambda_returns_are_the_recursive_td_lambda_targets() -> None:
    g = torch.Generator().manual_seed(0)
    t, b = 6, 4
    rewards, q = torch.randn(t, b, generator=g), torch.randn(t, b, generator=g)
    done = torch.rand(t, b, generator=g) < 0.3
    terminated = done & (torch.rand(t, b, generator=g) < 0.5)
    truncated = (done & ~terminated).reshape(-1).nonzero().reshape(-1)
    final, last = torch.randn(truncated.numel(), generator=g), torch.randn(b, generator=g)
    following = next_values(q, last, final, truncated, done)
    gamma, lam = 0.9, 0.8
    expected = torch.zeros(t, b)
    for env in range(b):
        running = following[t - 1, env]
        for step in range(t - 1, -1, -1):
            tail = running if (step < t - 1 and not done[step, env]) else following[step, env]
            live = 0.0 if terminated[step, env] else 1.0
            running = rewards[step, env] + gamma * live * ((1 - lam) * following[step, env] + lam * tail)
            expected[step, env] = running
    got = lambda_returns(rewards, q, following, terminated, done, gamma=gamma, lam=lam)
    torch.testing.assert_close(got, expected)


def test_value_norm_tracks_the_returns_and_round_trips() -> None:
    norm = ValueNorm(beta=0.9)
    returns = torch.tensor([10.0, 12.0, 14.0])
    for _ in range(200):
        norm.update(returns)
    mean, std = norm.stats()
    assert float(mean) == pytest.approx(12.0, rel=1e-6) and float(std) == pytest.approx(math.sqrt(8.0 / 3.0), rel=1e-4)
    torch.testing.assert_close(norm.denormalize(norm.normalize(returns)), returns)
    off = ValueNorm(beta=0.9, enabled=False)
    off.update(returns)
    assert torch.equal(off.normalize(returns), returns) and float(off.debias) == 0.0


# ---------------------------------------------------------------------- policies


@pytest.mark.parametrize("kind", ON_POLICY)
@pytest.mark.parametrize("n", [1, 9, 12])
def test_every_policy_flies_any_swarm_size_inside_the_action_space(kind: str, n: int) -> None:
    policy = build_algorithm_policy(small_spec(kind), DRONE, OBSERVATION)
    with torch.no_grad():
        actions = policy(random_obs(3, n, seed=n))
    assert actions.shape == (3, n, 3) and torch.isfinite(actions).all()
    assert float(actions.norm(dim=-1).max()) <= DRONE.v_max * (1 + 1e-6)


@pytest.mark.parametrize("kind", ON_POLICY)
def test_policies_are_permutation_equivariant_and_ignore_padding(kind: str) -> None:
    policy = build_algorithm_policy(small_spec(kind, encoder="gat"), DRONE, OBSERVATION)
    for p in policy.parameters():  # start from visibly non-trivial outputs (the output layers start near zero)
        if p.dim() > 1:
            torch.nn.init.normal_(p, std=0.3)
    obs = random_obs(2, 5, seed=1)
    with torch.no_grad():
        actions = policy(obs)
        order = torch.tensor([3, 0, 4, 1, 2])
        shuffled = policy(obs.map(lambda x: x[:, order]))
        torch.testing.assert_close(shuffled, actions[:, order])
        # padding: more empty neighbour and obstacle slots, holding garbage, change nothing
        padded = Observation(
            self_features=obs.self_features,
            neighbours=torch.cat([obs.neighbours, torch.full((2, 5, 2, 6), 7.0)], dim=2),
            neighbour_mask=torch.cat([obs.neighbour_mask, torch.zeros(2, 5, 2, dtype=torch.bool)], dim=2),
            obstacles=torch.cat([obs.obstacles, torch.full((2, 5, 1, 7), -3.0)], dim=2),
            obstacle_mask=torch.cat([obs.obstacle_mask, torch.zeros(2, 5, 1, dtype=torch.bool)], dim=2),
        )
        torch.testing.assert_close(policy(padded), actions)


def test_the_gaussian_policy_stores_the_pre_squash_sample_and_its_log_probability() -> None:
    algo = learner("mappo")
    obs = random_obs(8, 4, seed=3)
    algo.policy.log_std.data.fill_(1.5)  # wide: many samples land far outside the ball before the squash
    commands, stored = algo.collect(obs, torch.Generator().manual_seed(0), 0)
    sample = stored["sample"]
    assert float(sample.norm(dim=-1).max()) > 3.0  # unbounded, not clipped
    torch.testing.assert_close(commands, algo.action_space.squash(sample))
    mean, log_std = algo.policy.distribution(obs)
    normal = torch.distributions.Normal(mean, log_std.exp())
    torch.testing.assert_close(stored["log_prob"], normal.log_prob(sample).sum(-1), atol=1e-4, rtol=1e-5)


def test_coma_mixes_epsilon_into_its_policy_and_flies_the_greedy_command() -> None:
    algo = learner("coma")
    logits = torch.randn(5, 4, algo.policy.size)
    for eps in (0.0, 0.3, 1.0):
        mixed = mixed_log_probs(logits, eps).exp()
        torch.testing.assert_close(mixed, (1 - eps) * logits.softmax(-1) + eps / logits.shape[-1])
    obs = random_obs(4, 4, seed=5)
    with torch.no_grad():
        greedy = algo.policy.table[algo.policy.logits(obs).argmax(-1)]
        torch.testing.assert_close(algo.policy(obs), greedy)
    spec = ComaSpec()
    start, end, frames = spec.epsilon_start, spec.epsilon_end, spec.epsilon_anneal_frames
    assert algo.epsilon(0) == pytest.approx(start) and algo.epsilon(10 * frames) == pytest.approx(end)
    assert algo.epsilon(frames // 2) == pytest.approx(start + 0.5 * (end - start))


# ---------------------------------------------------------------------- messages


def test_attention_with_every_sender_masked_gives_zeros_not_nan() -> None:
    q, k, v = torch.randn(2, 3, 4), torch.randn(2, 3, 4), torch.randn(2, 3, 5)
    hears = torch.ones(2, 3, 3, dtype=torch.bool)
    hears[0, 1] = False  # drone 1 of env 0 hears nobody
    out = masked_attention(q, k, v, hears)
    assert torch.isfinite(out).all() and torch.equal(out[0, 1], torch.zeros(5))
    nobody = masked_attention(q, k, v, torch.zeros(2, 3, 3, dtype=torch.bool))
    assert torch.equal(nobody, torch.zeros(2, 3, 5))
    q.requires_grad_(True)
    masked_attention(q, k, v, hears).sum().backward()
    assert torch.isfinite(q.grad).all()


def test_messages_stay_within_one_environment() -> None:
    policy = build_algorithm_policy(small_spec("tarmac"), DRONE, OBSERVATION)
    for layer in policy.body.comm.message:  # the message path starts at zero: open it
        torch.nn.init.normal_(layer.weight, std=0.5)
    obs = random_obs(3, 4, seed=2)
    changed = obs.map(torch.clone)
    changed.self_features[1, 2] += 5.0  # env 1, drone 2 sees something else
    with torch.no_grad():
        before, after = policy(obs), policy(changed)
    assert torch.equal(before[0], after[0]) and torch.equal(before[2], after[2])  # other environments: bit for bit
    assert not torch.allclose(before[1, 0], after[1, 0])  # its own environment's other drones hear it


def test_the_hearing_mask_is_block_diagonal_and_the_radius_uses_metres() -> None:
    obs = random_obs(2, 3, seed=0)
    goal_offsets = torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [2.0, 0.0, 0.0]])  # (g − p_i) / position_scale
    obs.self_features[..., 6:9] = goal_offsets
    scale = OBSERVATION.position_scale
    hears = hearing_mask(obs, position_scale=scale, radius=0.5 * scale, self_messages=False)
    assert hears.shape == (2, 3, 3)  # per environment: no entry joins two environments
    assert hears[0].tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    alone = TargetedComm(8, rounds=2, key_dim=4, value_dim=6)
    for layer in alone.message:
        torch.nn.init.normal_(layer.weight)
    out = alone(torch.randn(2, 3, 8), hears)
    assert torch.isfinite(out).all()
    padded = hearing_mask(obs, position_scale=scale, radius=None, self_messages=True,
                          drone_mask=torch.tensor([[True, True, False], [True, True, True]]))
    assert not padded[0, 2].any() and not padded[0, :, 2].any() and padded[1].all()


# ---------------------------------------------------------------------- COMA


@pytest.mark.parametrize("parts", [(), ("slot", "neighbours")])
def test_coma_baseline_is_the_policy_weighted_sum_over_one_drones_actions(parts: tuple[str, ...]) -> None:
    """Brute force: Q_i(s, (u_−i, u)) for every u of drone i, by feeding each joint action through the critic."""
    torch.manual_seed(0)
    u, n = 6, 3
    encoder = torch.nn.Linear(12, 8)
    lookahead = Lookahead(parts=parts, dt=DT, position_scale=OBSERVATION.position_scale,
                          velocity_scale=OBSERVATION.velocity_scale, fine_gain=10.0, reach=4.0)
    table = torch.randn(u, 3) * DRONE.v_max
    critic = CounterfactualCritic(lambda obs: encoder(obs.self_features), 8, table, [16, 16],  # type: ignore[arg-type]
                                  lookahead=lookahead, action_scale=DRONE.v_max)
    obs = random_obs(2, n, seed=4)
    actions = torch.randint(0, u, (2, n))
    q = critic(obs, actions)
    probs = torch.softmax(torch.randn(2, n, u), dim=-1)
    baseline = (probs * q).sum(-1)
    for i in range(n):
        brute = torch.zeros(2)
        for action in range(u):
            joint = actions.clone()
            joint[:, i] = action
            brute += probs[:, i, action] * critic(obs, joint)[:, i, action]
        torch.testing.assert_close(baseline[:, i], brute)
        # and drone i's own action does not move its own row
        other = actions.clone()
        other[:, i] = (other[:, i] + 1) % u
        torch.testing.assert_close(critic(obs, other)[:, i], q[:, i])


def test_the_coma_lookahead_reads_where_each_command_takes_the_drone() -> None:
    algo = learner("coma", critic_lookahead=["slot", "neighbours"])
    assert algo.critic.lookahead is not None and algo.critic.lookahead.parts == ("slot", "neighbours")
    obs = random_obs(2, 4, seed=3)
    view = obs.map(lambda x: x.unsqueeze(2))
    ahead = algo.critic.lookahead(view, algo.policy.table)
    assert ahead.shape == (2, 4, algo.policy.size, 8)
    one = algo.critic.lookahead(obs, algo.policy.table[5].expand(2, 4, 3))  # command 5 flown by every drone
    torch.testing.assert_close(ahead[:, :, 5], one)
    assert learner("coma", critic_lookahead=[]).critic.lookahead is None


def test_common_reward_counts_the_team_term_once_and_every_drone_penalty() -> None:
    class Step:
        terms = {name: torch.zeros(1, 3) for name in REWARD_TERMS}

    Step.terms["global"] = torch.full((1, 3), -0.4)
    Step.terms["collision"] = torch.tensor([[-1.6, -1.6, 0.0]])
    Step.terms["arrival"] = torch.tensor([[0.0, 0.0, 1.0]])
    assert common_reward(Step()).tolist() == pytest.approx([-0.4 - 3.2 + 1.0])  # type: ignore[arg-type]


class FakeStep:
    """The parts of a world step the learning rewards read."""

    def __init__(self, obs: Observation, n: int) -> None:
        g = torch.Generator().manual_seed(11)
        self.obs = obs
        self.reward, self.credit_reward = torch.randn(2, n, generator=g), torch.randn(2, n, generator=g)
        self.terms = {name: torch.zeros(2, n) for name in REWARD_TERMS}
        self.terms["global"] = torch.full((2, n), -0.3)
        self.done = torch.tensor([False, True])
        self.truncated = torch.tensor([False, False])  # env 1 terminated: Φ of its end state counts 0


@pytest.mark.parametrize("reward", ["own", "task"])
def test_ppo_learns_from_the_reward_its_spec_names_plus_the_shaping(reward: str) -> None:
    shaping = {"far_gain": 0.1, "near_gain": 0.0}
    algo = learner("mappo", learning_reward=reward, shaping=shaping)
    before, after = random_obs(2, 4, seed=1), random_obs(2, 4, seed=2)
    step = FakeStep(after, 4)
    base = step.credit_reward if reward == "own" else step.reward
    plain = learner("mappo", learning_reward=reward, shaping={"far_gain": 0.0, "near_gain": 0.0})
    torch.testing.assert_close(plain.learning_rewards(before, step), base)
    spec = algo.spec.shaping
    phi = lambda o: progress_potential(o, spec, OBSERVATION.position_scale)  # noqa: E731
    live = torch.tensor([1.0, 0.0]).unsqueeze(-1)
    expected = base + algo.spec.gamma * live * phi(after) - phi(before)
    torch.testing.assert_close(algo.learning_rewards(before, step), expected)


def test_coma_learns_the_common_reward_for_every_drone() -> None:
    algo = learner("coma", shaping={"far_gain": 0.0, "near_gain": 0.0})
    step = FakeStep(random_obs(2, 4, seed=2), 4)
    rewards = algo.learning_rewards(random_obs(2, 4, seed=1), step)
    assert rewards.shape == (2, 4)
    torch.testing.assert_close(rewards, torch.full((2, 4), -0.3))  # the global term once, no other term here


# ---------------------------------------------------------------------- updates and state


def test_the_first_minibatch_of_the_first_epoch_has_ratio_one() -> None:
    algo = learner("mappo", epochs=2, minibatches=3)
    rollout = fake_rollout(algo)
    seen: list[torch.Tensor] = []
    original = algo._minibatch_step

    def spy(obs, samples, old_log_probs, *rest):  # type: ignore[no-untyped-def]
        with torch.no_grad():
            mean, log_std = algo.policy.distribution(obs)
            seen.append(torch.exp(gaussian_log_prob(samples, mean, log_std) - old_log_probs))
        return original(obs, samples, old_log_probs, *rest)

    algo._minibatch_step = spy  # type: ignore[method-assign]
    stats = algo.update(rollout, torch.Generator().manual_seed(0))
    assert len(seen) == 6 and algo.updates == 6
    torch.testing.assert_close(seen[0], torch.ones_like(seen[0]), atol=1e-5, rtol=0)
    assert not torch.allclose(seen[-1], torch.ones_like(seen[-1]), atol=1e-5)  # later minibatches see a moved policy
    assert all(math.isfinite(v) for v in stats.values())


@pytest.mark.parametrize("kind", ON_POLICY)
def test_one_update_moves_actor_and_critic(kind: str) -> None:
    algo = learner(kind)
    before = {name: [p.detach().clone() for p in m.parameters()] for name, m in algo.networks.items()}
    stats = algo.update(fake_rollout(algo), torch.Generator().manual_seed(1))
    assert all(math.isfinite(v) for v in stats.values()), stats
    for name in ("policy", "value" if kind != "coma" else "critic"):
        moved = any(not torch.equal(a, b) for a, b in zip(before[name], algo.networks[name].parameters(), strict=True))
        assert moved, f"{name} did not move"
    assert algo.updates > 0


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.parametrize("interval", [2, 3])
def test_coma_copies_the_critic_into_its_target_every_interval(interval: int) -> None:
    algo = learner("coma", minibatches=2, target_update_interval=interval)
    algo.update(fake_rollout(algo), torch.Generator().manual_seed(0))  # two critic steps
    assert algo.critic_steps == 2
    assert same_weights(algo.critic, algo.target_critic) == (interval == 2)


def stored(state: dict) -> dict:
    tensors, skeleton = split_state(state, "algo")
    return join_state(tensors, skeleton)


@pytest.mark.parametrize("kind", ["mappo", "coma"])
def test_state_round_trip_gives_a_bit_identical_next_update(kind: str) -> None:
    original = learner(kind)
    original.update(fake_rollout(original, seed=0), torch.Generator().manual_seed(0))
    restored = learner(kind, seed=9)
    restored.load_state_dict(stored(original.state_dict()))
    assert restored.updates == original.updates
    rollout = fake_rollout(original, seed=5)
    assert original.update(rollout, torch.Generator().manual_seed(3)) == restored.update(rollout, torch.Generator().manual_seed(3))
    a, b = split_state(original.state_dict(), "algo")[0], split_state(restored.state_dict(), "algo")[0]
    assert any("value_norm" in key for key in a)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    with pytest.raises(ValueError, match="learner has"):
        learner("mappo" if kind == "coma" else "coma").load_state_dict(stored(original.state_dict()))


def test_registry_entries_name_the_on_policy_loop_and_the_specs_default_to_the_references() -> None:
    assert ON_POLICY == ["coma", "ippo", "mappo", "tarmac"]
    assert all(algorithm_entry(kind).loop == "on-policy" for kind in ON_POLICY)
    m = MappoSpec()  # OP's values where they transfer
    assert (m.clip, m.gae_lambda, m.gamma, m.lr_actor, m.adam_eps, m.max_grad_norm, m.huber_delta) == (
        0.2, 0.95, 0.99, 5e-4, 1e-5, 10.0, 10.0)
    c = ComaSpec()
    assert (c.td_lambda, c.epsilon_start, c.epsilon_end, c.epsilon_anneal_frames, c.lr_actor) == (0.8, 0.5, 0.01, 100_000, 5e-4)


def test_the_on_policy_page_reads_its_defaults_table_from_the_models() -> None:
    root = Path(__file__).resolve().parents[1]
    loader = importlib.util.spec_from_file_location("gen_onpolicy_table", root / "scripts" / "gen_onpolicy_table.py")
    module = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(module)
    page = (root / "docs" / "on-policy.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- onpolicy-defaults:start -->\n(.*?)<!-- onpolicy-defaults:end -->", page, re.S)
    assert found, "docs/on-policy.md lost its defaults-table markers"
    assert found.group(1) == module.defaults_table(), "regenerate: python scripts/gen_onpolicy_table.py --write"
    assert f"| `clip` | `{MappoSpec().clip}` |" in found.group(1)
