"""The MADDPG-family update, its registry and state, and the replay buffer."""

from __future__ import annotations

import math

import pytest
import torch
from pydantic import TypeAdapter

from ldectl.algos.learner import Batch
from ldectl.algos.maddpg_family import MaddpgFamily, build_policy
from ldectl.algos.registry import ALGORITHMS, build_algorithm
from ldectl.sim.types import Observation
from ldectl.specs.experiment import AlgorithmSpec
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, ObservationSpec
from ldectl.store.state_tensors import join_state, split_state
from ldectl.training.replay import ReplayBuffer

N, K, M = 4, 3, 2
SMALL = {"embed_dim": 16, "actor_hidden": [32, 32], "critic_hidden": [32, 32]}
DRONE = DroneSpec()
DT = EpisodeSpec().dt
OBSERVATION = ObservationSpec(max_neighbours=K, max_obstacles=M)


pytestmark = pytest.mark.usefixtures("one_thread")


def small_spec(kind: str, **overrides: object) -> AlgorithmSpec:
    fields = dict(SMALL, kind=kind, **overrides)
    if kind != "maddpg":
        fields |= {"gat_heads": 2}
    return TypeAdapter(AlgorithmSpec).validate_python(fields)


def learner(kind: str, seed: int = 0, **overrides: object) -> MaddpgFamily:
    return build_algorithm(small_spec(kind, **overrides), DRONE, OBSERVATION, N, "cpu", seed=seed, dt=DT)


def random_obs(b: int, seed: int, n: int = N) -> Observation:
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


def random_batch(b: int = 32, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed + 1000)
    rewards = torch.randn(b, N, generator=g)
    return Batch(
        obs=random_obs(b, seed),
        actions=DRONE.v_max * (torch.rand(b, N, 3, generator=g) - 0.5),
        rewards=rewards,
        team_reward=rewards.mean(-1),
        next_obs=random_obs(b, seed + 1),
        terminated=torch.rand(b, generator=g) < 0.2,
    )


def parameters(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


@pytest.mark.parametrize("kind", sorted(k for k, entry in ALGORITHMS.items() if entry.loop == "off-policy"))
def test_one_update_changes_every_network_and_returns_finite_losses(kind: str) -> None:
    algo = learner(kind)
    before = {name: parameters(m) for name, m in algo.modules().items()}
    stats = algo.update(random_batch())
    assert all(isinstance(v, float) and torch.isfinite(torch.tensor(v)) for v in stats.values()), stats
    assert {"critic_loss", "global_critic_loss", "actor_loss", "critic_grad_norm", "actor_grad_norm"} <= set(stats)
    for name, module in algo.modules().items():
        changed = any(not torch.equal(a, b) for a, b in zip(before[name], module.parameters(), strict=True))
        assert changed, f"{name} did not move"
    assert algo.updates == 1


def test_lde_maddpg_has_a_local_critic_and_the_others_do_not() -> None:
    assert learner("lde-maddpg").local_critic is not None
    for kind in ("gat-maddpg", "maddpg"):
        algo = learner(kind)
        assert algo.local_critic is None and algo.beta == 0.0 and algo.lam == 0.0
        assert "local_critic" not in algo.modules()
        assert "local_critic_loss" not in algo.update(random_batch())


def test_soft_update_moves_targets_by_tau() -> None:
    algo = learner("lde-maddpg", tau=0.25)
    with torch.no_grad():
        for p in algo.policy.parameters():
            p.add_(1.0)
    modules = algo.modules()
    old = {name: parameters(modules[f"target_{name}"]) for name in modules if not name.startswith("target_")}
    algo.soft_update_targets()
    for name, old_target in old.items():
        for t_old, online, t_new in zip(
            old_target, modules[name].parameters(), modules[f"target_{name}"].parameters(), strict=True
        ):
            torch.testing.assert_close(t_new, t_old + 0.25 * (online.detach() - t_old), atol=1e-7, rtol=0)


def test_targets_bootstrap_unless_terminated() -> None:
    algo = learner("lde-maddpg", target_noise=0.0)  # the smoothing noise has a test of its own
    batch = random_batch()
    batch.terminated = torch.ones_like(batch.terminated)
    y_global, y_local = algo.targets(batch)
    rewards, team = algo.learning_rewards(batch)
    assert torch.equal(y_global, team) and torch.equal(y_local, rewards)
    batch.terminated = torch.zeros_like(batch.terminated)  # time-limit truncation is not an end
    y_global, _ = algo.targets(batch)
    with torch.no_grad():
        next_z = algo.target_critic_encoder(batch.next_obs)
        next_actions = algo.target_policy(batch.next_obs)
        next_q = algo.target_global_critic(next_z, next_actions, algo.lookahead(batch.next_obs, next_actions))
        expected = algo.learning_rewards(batch)[1] + algo.gamma * next_q
    torch.testing.assert_close(y_global, expected)


def slot_obs(distances: list[float], scale: float) -> Observation:
    """One transition's observation with drone i at ``distances[i]`` metres from its slot (along x)."""
    obs = random_obs(1, seed=7)
    features = torch.zeros(1, N, 12)
    features[0, :, 3] = torch.tensor(distances) / scale
    return Observation(**{**obs.__dict__, "self_features": features})


def test_learning_rewards_add_the_potential_based_progress_shaping() -> None:
    shaping = {"far_gain": 0.1, "near_gain": 2.0, "near_radius": 0.5}
    algo = learner("lde-maddpg", shaping=shaping)
    scale = OBSERVATION.position_scale
    before, after = [3.0, 1.0, 0.2, 5.0], [2.0, 0.4, 0.0, 6.0]
    batch = random_batch(b=1)
    batch.obs, batch.next_obs = slot_obs(before, scale), slot_obs(after, scale)
    batch.terminated = torch.zeros(1, dtype=torch.bool)

    def phi(d: float) -> float:
        return -0.1 * d - 2.0 * 0.5 * math.log(1.0 + d / 0.5)

    rewards, team = algo.learning_rewards(batch)
    shaped = [algo.gamma * phi(a) - phi(b) for b, a in zip(before, after, strict=True)]
    expected = [r + f for r, f in zip(batch.rewards[0].tolist(), shaped, strict=True)]
    assert rewards[0].tolist() == pytest.approx(expected, abs=1e-5)
    assert team.item() == pytest.approx(batch.team_reward.item() + sum(shaped) / N, abs=1e-5)
    assert shaped[0] > 0 and shaped[3] < 0  # closing in pays, drifting off costs
    batch.terminated = torch.ones(1, dtype=torch.bool)  # Φ of a terminal state is 0
    rewards, _ = algo.learning_rewards(batch)
    assert rewards[0].tolist() == pytest.approx([r - phi(b) for r, b in zip(batch.rewards[0].tolist(), before, strict=True)], abs=1e-5)


def test_zero_shaping_gains_leave_the_rewards_alone() -> None:
    algo = learner("maddpg", shaping={"far_gain": 0.0, "near_gain": 0.0})
    batch = random_batch()
    rewards, team = algo.learning_rewards(batch)
    assert rewards is batch.rewards and team is batch.team_reward


def test_target_noise_is_clipped_and_repeats_for_the_same_update() -> None:
    algo = learner("lde-maddpg", target_noise=0.5, target_noise_clip=0.1)
    like = torch.zeros(64, N, 3)
    first = algo._target_noise(like)
    assert first.abs().max().item() == pytest.approx(0.1 * DRONE.v_max)  # std 5 m/s, clipped at 1 m/s
    assert torch.equal(first, algo._target_noise(like))
    algo.updates += 1
    assert not torch.equal(first, algo._target_noise(like))
    batch = random_batch()
    batch.terminated = torch.zeros_like(batch.terminated)
    plain = learner("lde-maddpg", target_noise=0.0)  # same seed, same weights
    assert not torch.allclose(algo.targets(batch)[0], plain.targets(batch)[0])


@pytest.mark.parametrize("kind", ["lde-maddpg", "maddpg"])
def test_critic_regresses_a_known_reward(kind: str) -> None:
    # Every transition terminates, so the targets are the rewards themselves:
    # r_i = −‖a_i / v_max‖², a function the critics can fit from the actions.
    # The best constant guess has a loss of Var(r_team) + λ·Σ_i Var(r_i); the
    # critics must get well below it, so they learned the dependence on a_i.
    batch = random_batch(b=32, seed=3)
    batch.actions = 2.0 * batch.actions  # uniform in [-v_max, v_max]³
    batch.terminated = torch.ones_like(batch.terminated)
    batch.rewards = -(batch.actions / DRONE.v_max).square().sum(-1)
    batch.team_reward = batch.rewards.mean(-1)
    algo = learner(kind, lr_critic=3e-3)
    constant_guess = float(batch.team_reward.var(correction=0) + algo.lam * batch.rewards.var(0, correction=0).sum())
    losses = [algo.update(batch)["critic_loss"] for _ in range(300)]
    assert sum(losses[-5:]) / 5 < 0.5 * constant_guess < losses[0], [round(v / constant_guess, 3) for v in losses[::10]]


def stored(state: dict) -> dict:
    """``state`` after the trip through a checkpoint: named tensors plus a JSON skeleton, and back."""
    tensors, skeleton = split_state(state, "algo")
    return join_state(tensors, skeleton)


def test_state_round_trip_gives_a_bit_identical_next_update() -> None:
    original = learner("lde-maddpg", seed=0)
    for seed in range(2):
        original.update(random_batch(seed=seed))
    restored = learner("lde-maddpg", seed=7)
    restored.load_state_dict(stored(original.state_dict()))
    assert restored.updates == 2
    batch = random_batch(seed=5)
    assert original.update(batch) == restored.update(batch)
    a, b = split_state(original.state_dict(), "algo")[0], split_state(restored.state_dict(), "algo")[0]
    assert a.keys() == b.keys()
    assert any(key.startswith("algo/optimizers/critic/state/") for key in a)
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_state_is_a_copy_and_another_learners_state_is_refused() -> None:
    algo = learner("gat-maddpg")
    algo.update(random_batch())
    state = split_state(algo.state_dict(), "algo")[0]
    snapshot = {k: v.clone() for k, v in state.items()}
    algo.update(random_batch(seed=1))
    assert all(torch.equal(state[k], snapshot[k]) for k in state)
    with pytest.raises(ValueError, match="a gat-maddpg learner has"):
        algo.load_state_dict(stored(learner("lde-maddpg").state_dict()))


def test_policy_state_restores_the_policy_for_evaluation() -> None:
    spec = small_spec("lde-maddpg")
    algo = build_algorithm(spec, DRONE, OBSERVATION, N, "cpu", seed=0, dt=DT)
    algo.update(random_batch())
    policy = build_policy(spec, DRONE, OBSERVATION)
    policy.load_state_dict(algo.policy.state_dict())
    obs = random_obs(3, seed=9, n=11)  # another swarm size
    with torch.no_grad():
        assert torch.equal(policy(obs), algo.policy(obs))


def test_act_adds_seeded_noise_and_stays_in_the_action_space() -> None:
    algo = learner("lde-maddpg")
    obs = random_obs(16, seed=2)
    with torch.no_grad():
        assert torch.equal(algo.act(obs), algo.policy(obs))
    first = algo.act(obs, 2.0, torch.Generator().manual_seed(4))
    second = algo.act(obs, 2.0, torch.Generator().manual_seed(4))
    assert torch.equal(first, second)
    assert first.norm(dim=-1).max() <= DRONE.v_max * (1 + 1e-6)
    assert first.norm(dim=-1).max() > 0.99 * DRONE.v_max  # noise of 2·v_max saturates some commands


def test_concat_global_critic_is_tied_to_the_swarm_size() -> None:
    algo = learner("maddpg")
    with pytest.raises(ValueError, match="built for 4 drones"):
        five = {"obs": random_obs(32, 0, n=5), "next_obs": random_obs(32, 1, n=5), "actions": torch.zeros(32, 5, 3)}
        algo.update(Batch(**{**random_batch().__dict__, **five, "rewards": torch.zeros(32, 5)}))


# ---------------------------------------------------------------------- replay


def replay(capacity: int, **kwargs: object) -> ReplayBuffer:
    return ReplayBuffer(capacity, num_agents=N, action_dims=3, max_neighbours=K, max_obstacles=M, **kwargs)


def numbered(b: int, start: int) -> tuple[Observation, torch.Tensor, torch.Tensor, torch.Tensor, Observation, torch.Tensor]:
    """B transitions whose every field encodes its transition number (start, start+1, …)."""
    ids = torch.arange(start, start + b, dtype=torch.float32)

    def obs(offset: float) -> Observation:
        v = ids + offset
        return Observation(
            self_features=v.view(b, 1, 1).expand(b, N, 12).clone(),
            neighbours=v.view(b, 1, 1, 1).expand(b, N, K, 6).clone(),
            neighbour_mask=(ids.long() % 2 == 0).view(b, 1, 1).expand(b, N, K).clone(),
            obstacles=v.view(b, 1, 1, 1).expand(b, N, M, 7).clone(),
            obstacle_mask=(ids.long() % 3 == 0).view(b, 1, 1).expand(b, N, M).clone(),
        )

    return (
        obs(0.0),
        ids.view(b, 1, 1).expand(b, N, 3).clone(),
        ids.view(b, 1).expand(b, N).clone(),
        ids.clone(),
        obs(0.5),
        ids.long() % 5 == 0,
    )


def check_consistent(batch: Batch) -> torch.Tensor:
    """Every field of each sampled transition comes from the same stored transition; returns the ids."""
    ids = batch.team_reward
    assert torch.equal(batch.actions, ids.view(-1, 1, 1).expand_as(batch.actions))
    assert torch.equal(batch.rewards, ids.view(-1, 1).expand_as(batch.rewards))
    assert torch.equal(batch.obs.neighbours[:, 0, 0, 0], ids)
    assert torch.equal(batch.next_obs.obstacles[:, 0, 0, 0], ids + 0.5)
    assert torch.equal(batch.obs.neighbour_mask[:, 0, 0], ids.long() % 2 == 0)
    assert torch.equal(batch.terminated, ids.long() % 5 == 0)
    return ids


def test_replay_wraps_and_samples_whole_transitions() -> None:
    buffer = replay(10)
    for start in (0, 4, 8):  # 12 transitions into 10 slots
        buffer.add(*numbered(4, start))
    assert len(buffer) == 10 and buffer.position == 2
    ids = check_consistent(buffer.sample(500, torch.Generator().manual_seed(0)))
    assert set(ids.long().tolist()) == set(range(2, 12))  # the two oldest were overwritten


def test_replay_keeps_the_last_rows_of_an_oversized_batch() -> None:
    buffer = replay(5)
    buffer.add(*numbered(3, 0))
    buffer.add(*numbered(7, 100))
    ids = check_consistent(buffer.sample(200, torch.Generator().manual_seed(1)))
    assert set(ids.long().tolist()) == set(range(102, 107))


def test_replay_state_round_trip_and_seeded_sampling() -> None:
    buffer = replay(8)
    buffer.add(*numbered(6, 0))
    buffer.add(*numbered(5, 6))
    restored = replay(8)
    restored.load_state_tensors({k: v.clone() for k, v in buffer.state_tensors().items()})
    assert (restored.position, restored.size) == (buffer.position, buffer.size)
    a = buffer.sample(64, torch.Generator().manual_seed(3))
    b = restored.sample(64, torch.Generator().manual_seed(3))
    for x, y in zip(a.obs.tensors().values(), b.obs.tensors().values(), strict=True):
        assert torch.equal(x, y)
    assert torch.equal(a.actions, b.actions)
    with pytest.raises(ValueError, match="holds 8 transitions and this one 9"):
        replay(9).load_state_tensors(buffer.state_tensors())


def test_replay_capacity_is_capped_by_memory_and_half_precision_samples_float32() -> None:
    buffer = replay(1_000_000, max_bytes=100_000)
    assert buffer.capacity == 100_000 // buffer.bytes_per_transition < 1_000_000
    assert buffer.nbytes <= 100_000
    half = replay(16, obs_dtype=torch.float16)
    half.add(*numbered(4, 0))
    batch = half.sample(8, torch.Generator().manual_seed(0))
    assert batch.obs.self_features.dtype == torch.float32
    check_consistent(batch)


def test_replay_rejects_bad_shapes_and_empty_sampling() -> None:
    buffer = replay(4)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(2, torch.Generator())
    obs, actions, reward, team, next_obs, terminated = numbered(2, 0)
    with pytest.raises(ValueError, match="actions has shape"):
        buffer.add(obs, actions[..., :2], reward, team, next_obs, terminated)
