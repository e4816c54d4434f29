"""The gymnasium, gymnasium-vector and PettingZoo adapters over the batched World."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import ldectl.envs
from ldectl.envs import SwarmEnv, SwarmVectorEnv
from ldectl.errors import SpecError
from ldectl.sim import World
from ldectl.specs import load_formation, load_scenario

INFO_KEYS = {"positions", "velocities", "slot_targets", "obstacle_positions", "obstacle_radius", "obstacle_mask", "time",
             "rewards", "collided", "arrived"}
SHORT = {"episode": {"t_max": 0.5}}  # 5-step episodes


@pytest.fixture(autouse=True)
def _quiet_infinite_bounds():
    # observations are unbounded (a drone may leave the airspace); check_env warns about that
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped.*")
        yield


def test_check_env_passes_unwrapped_and_wrapped() -> None:
    env = gymnasium.make("ldectl/Swarm-v0", scenario="s7", formation="diamond-9")
    check_env(env.unwrapped)
    check_env(env)


def test_spaces_and_info() -> None:
    env = gymnasium.make("ldectl/Swarm-v0", scenario="s1", formation="diamond-9")
    n, spec = 9, load_scenario("s1")
    assert env.action_space.shape == (n, spec.drone.action_dims)
    assert env.action_space.high.max() == pytest.approx(spec.drone.v_max)
    assert env.observation_space["self_features"].shape == (n, 12)
    assert env.observation_space["neighbours"].shape == (n, spec.observation.max_neighbours, 6)
    obs, info = env.reset(seed=1)
    assert obs in env.observation_space
    assert INFO_KEYS <= set(info)
    obs, reward, terminated, truncated, info = env.step(np.zeros((n, 3), dtype=np.float32))
    assert isinstance(reward, float) and not terminated and not truncated
    assert info["positions"].shape == (n, 3) and info["slot_targets"].shape == (n, 3)
    assert info["obstacle_positions"].shape == (1, 3)
    assert info["rewards"].shape == (n,) and info["collided"].dtype == np.bool_ and info["arrived"].shape == (n,)
    assert info["time"] == pytest.approx(spec.episode.dt)
    assert reward == pytest.approx(float(info["rewards"].mean()), abs=1e-6)


def test_reset_seed_is_the_world_episode_seed() -> None:
    env = SwarmEnv("s1", "diamond-9")
    _, info = env.reset(seed=7)
    world = World(load_scenario("s1"), load_formation("diamond-9"), 2)
    world.reset([3, 7])
    np.testing.assert_allclose(info["positions"], world.positions[1].numpy())


def test_overrides_shorten_the_episode_and_typos_fail() -> None:
    env = gymnasium.make("ldectl/Swarm-v0", scenario="s1", formation="line-5", **SHORT)
    env.reset(seed=0)
    ends = [env.step(np.zeros((5, 3), dtype=np.float32))[2:] for _ in range(5)]
    terminated, truncated, info = ends[-1]
    assert truncated and not terminated and not any(t or tr for t, tr, _ in ends[:-1])
    assert set(info["episode_metrics"]) >= {"collision_rate", "completion_rate", "seed"}
    with pytest.raises(SpecError):
        SwarmEnv("s1", "line-5", episode={"t_maximum": 3})


def test_vector_env_shapes_and_next_step_autoreset() -> None:
    envs = gymnasium.make_vec("ldectl/Swarm-v0", num_envs=3, scenario="s1", formation="line-5", **SHORT)
    assert isinstance(envs.unwrapped, SwarmVectorEnv)
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    obs, infos = envs.reset(seed=10)
    assert obs["self_features"].shape == (3, 5, 12) and obs in envs.observation_space
    np.testing.assert_array_equal(infos["seed"], [10, 11, 12])
    actions = np.zeros((3, 5, 3), dtype=np.float32)
    for _ in range(5):
        obs, rewards, terminated, truncated, infos = envs.step(actions)
    assert rewards.shape == (3,) and truncated.all() and not terminated.any()
    assert np.isfinite(infos["episode_metrics"]["collision_rate"]).all() and infos["_episode_metrics"].all()
    assert infos["positions"].shape == (3, 5, 3) and infos["rewards"].shape == (3, 5)
    # next step: reset instead of step
    obs, rewards, terminated, truncated, infos = envs.step(actions)
    assert not truncated.any() and not terminated.any() and (rewards == 0).all()
    np.testing.assert_array_equal(infos["time"], 0.0)
    assert "episode_metrics" not in infos
    obs, rewards, *_ = envs.step(actions)
    assert (rewards != 0).all()


def test_vector_env_envs_finish_and_reset_independently() -> None:
    envs = SwarmVectorEnv(2, "s1", "line-5", **SHORT)
    envs.reset(seed=0)
    actions = np.zeros((2, 5, 3), dtype=np.float32)
    envs.step(actions)
    envs.world.reset_at(torch.tensor([False, True]), torch.tensor([5]))  # env 1 restarts one step later
    for _ in range(4):
        _, _, _, truncated, infos = envs.step(actions)
    assert truncated.tolist() == [True, False]
    assert infos["_episode_metrics"].tolist() == [True, False]
    metrics = infos["episode_metrics"]["collision_rate"]
    assert np.isfinite(metrics[0]) and np.isnan(metrics[1])
    _, rewards, _, truncated, infos = envs.step(actions)
    assert truncated.tolist() == [False, True] and rewards[0] == 0.0 and infos["time"][0] == 0.0
    assert infos["episode_metrics"]["seed"][1] == 5


def test_parallel_env_passes_the_api_test() -> None:
    from pettingzoo.test import parallel_api_test

    env = ldectl.envs.parallel_env(scenario="s7", formation="diamond-9", episode={"t_max": 3.0})
    assert env.possible_agents[0] == "drone_0" and len(env.possible_agents) == 9
    spec = load_scenario("s7").observation
    k, m = spec.max_neighbours, spec.max_obstacles
    assert env.observation_space("drone_3").shape == (12 + 7 * k + 8 * m,)
    assert env.action_space("drone_3").shape == (3,)
    parallel_api_test(env, num_cycles=40)


def test_parallel_env_rewards_are_per_drone() -> None:
    env = ldectl.envs.parallel_env(scenario="s1", formation="line-5")
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) and obs["drone_0"].dtype == np.float32
    _, rewards, terminations, truncations, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
    assert set(rewards) == set(env.possible_agents) and not any(terminations.values())
    assert infos["drone_0"]["position"].shape == (3,) and env.state().shape == (5 * 9,)
