"""Encoders, actor and critics: invariances, padding, swarm sizes, action spaces."""

from __future__ import annotations

import math

import pytest
import torch

from ldectl.nn import ActionSpace, Actor, ConcatCritic, GATEncoder, LocalCritic, MLPEncoder, Policy, SetCritic
from ldectl.nn.critics import neighbour_lookahead, slot_lookahead
from ldectl.sim.types import Observation
from ldectl.specs.experiment import LdeMaddpgSpec
from ldectl.specs.scenario import DroneSpec

EMBED = 16


pytestmark = pytest.mark.usefixtures("one_thread")


def random_obs(b: int, n: int, k: int, m: int, seed: int = 0, p_neighbour: float = 0.6, p_obstacle: float = 0.5) -> Observation:
    """Observations with random masks; padded slots hold zeros, as the simulator writes them."""
    g = torch.Generator().manual_seed(seed)
    neighbour_mask = torch.rand(b, n, k, generator=g) < p_neighbour
    obstacle_mask = torch.rand(b, n, m, generator=g) < p_obstacle
    return Observation(
        self_features=torch.randn(b, n, 12, generator=g),
        neighbours=torch.randn(b, n, k, 6, generator=g) * neighbour_mask.unsqueeze(-1),
        neighbour_mask=neighbour_mask,
        obstacles=torch.randn(b, n, m, 7, generator=g) * obstacle_mask.unsqueeze(-1),
        obstacle_mask=obstacle_mask,
    )


def make_policy(encoder: str = "gat", drone: DroneSpec | None = None, k: int = 8, m: int = 4, seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    space = ActionSpace.from_drone(drone or DroneSpec())
    gain = LdeMaddpgSpec().slot_fine_gain
    enc = GATEncoder(EMBED, layers=2, heads=2, fine_gain=gain) if encoder == "gat" else MLPEncoder(EMBED, k, m, fine_gain=gain)
    return Policy(enc, Actor(EMBED, [32, 32], space))


def permute_drones(obs: Observation, perm: torch.Tensor) -> Observation:
    return obs.map(lambda t: t[:, perm])


def test_permuting_drones_permutes_actions_and_leaves_the_set_critic_unchanged() -> None:
    obs = random_obs(3, 7, 5, 3)
    policy = make_policy()
    critic = SetCritic(EMBED, 3, [32, 32], action_scale=10.0)
    local = LocalCritic(EMBED, 3, [32, 32], action_scale=10.0)
    perm = torch.randperm(7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        z, actions = policy.embed(obs), policy(obs)
        z_p, actions_p = policy.embed(permute_drones(obs, perm)), policy(permute_drones(obs, perm))
        torch.testing.assert_close(actions_p, actions[:, perm], atol=1e-5, rtol=0)
        torch.testing.assert_close(critic(z_p, actions_p), critic(z, actions), atol=1e-5, rtol=0)
        torch.testing.assert_close(local(z_p, actions_p), local(z, actions)[:, perm], atol=1e-5, rtol=0)


def _pad(obs: Observation, extra_k: int, extra_m: int, fill: float) -> Observation:
    """The same observation with extra masked slots holding ``fill`` (garbage) values."""
    b, n, _ = obs.self_features.shape

    def grow(values: torch.Tensor, mask: torch.Tensor, extra: int) -> tuple[torch.Tensor, torch.Tensor]:
        pad = torch.full((b, n, extra, values.shape[-1]), fill)
        return torch.cat([values, pad], dim=2), torch.cat([mask, torch.zeros(b, n, extra, dtype=torch.bool)], dim=2)

    neighbours, neighbour_mask = grow(obs.neighbours, obs.neighbour_mask, extra_k)
    obstacles, obstacle_mask = grow(obs.obstacles, obs.obstacle_mask, extra_m)
    return Observation(obs.self_features, neighbours, neighbour_mask, obstacles, obstacle_mask)


def test_gat_encoder_ignores_slot_order_padding_and_garbage_under_the_mask() -> None:
    obs = random_obs(4, 6, 5, 3, seed=2)
    encoder = make_policy().encoder
    g = torch.Generator().manual_seed(3)
    # shuffle the neighbour and obstacle slots (masks with them)
    kp, mp = torch.randperm(5, generator=g), torch.randperm(3, generator=g)
    shuffled = Observation(
        obs.self_features,
        obs.neighbours[:, :, kp],
        obs.neighbour_mask[:, :, kp],
        obs.obstacles[:, :, mp],
        obs.obstacle_mask[:, :, mp],
    )
    # garbage (even NaN) in every masked slot
    garbage = Observation(
        obs.self_features,
        torch.where(obs.neighbour_mask.unsqueeze(-1), obs.neighbours, torch.randn(obs.neighbours.shape, generator=g) * 1e3),
        obs.neighbour_mask,
        torch.where(obs.obstacle_mask.unsqueeze(-1), obs.obstacles, torch.tensor(float("nan"))),
        obs.obstacle_mask,
    )
    with torch.no_grad():
        reference = encoder(obs)
        for variant in (shuffled, garbage, _pad(obs, 4, 2, 0.0), _pad(obs, 3, 5, 77.0), _pad(obs, 1, 1, float("nan"))):
            torch.testing.assert_close(encoder(variant), reference, atol=1e-5, rtol=0)


def test_empty_neighbourhood_and_no_obstacles_equal_zero_slots() -> None:
    obs = random_obs(2, 5, 4, 3, seed=4, p_neighbour=0.0, p_obstacle=0.0)
    empty = Observation(
        obs.self_features,
        torch.zeros(2, 5, 0, 6),
        torch.zeros(2, 5, 0, dtype=torch.bool),
        torch.zeros(2, 5, 0, 7),
        torch.zeros(2, 5, 0, dtype=torch.bool),
    )
    encoder = make_policy().encoder
    with torch.no_grad():
        torch.testing.assert_close(encoder(obs), encoder(empty), atol=1e-6, rtol=0)
        pooled = encoder.neighbour_encoder(obs.self_features[..., :3], obs.neighbours, obs.neighbour_mask)
        assert torch.equal(pooled, torch.zeros_like(pooled))
        assert torch.equal(
            encoder.obstacle_encoder(empty.obstacles, empty.obstacle_mask), torch.zeros(2, 5, encoder.obstacle_encoder.out_dim)
        )


def test_neighbours_change_the_embedding() -> None:
    obs = random_obs(2, 4, 3, 2, seed=5, p_neighbour=1.0)
    alone = Observation(obs.self_features, obs.neighbours, torch.zeros_like(obs.neighbour_mask), obs.obstacles, obs.obstacle_mask)
    encoder = make_policy().encoder
    with torch.no_grad():
        assert (encoder(obs) - encoder(alone)).abs().max() > 1e-4


@pytest.mark.parametrize("encoder", ["gat", "mlp"])
@pytest.mark.parametrize("n", [1, 9, 12, 40])
@pytest.mark.parametrize("k, m", [(8, 4), (0, 4), (8, 0), (0, 0)])
def test_policy_runs_for_any_swarm_size_and_empty_slots(encoder: str, n: int, k: int, m: int) -> None:
    policy = make_policy(encoder, k=k, m=m)
    with torch.no_grad():
        actions = policy(random_obs(2, n, k, m, seed=n))
    assert actions.shape == (2, n, 3)
    assert torch.isfinite(actions).all()


def test_mlp_encoder_fits_other_padding() -> None:
    policy = make_policy("mlp", k=4, m=2)
    obs = random_obs(2, 3, 4, 2, seed=6)
    with torch.no_grad():
        reference = policy(obs)
        torch.testing.assert_close(policy(_pad(obs, 3, 2, 5.0)), reference, atol=1e-6, rtol=0)  # extra masked slots dropped
        assert policy(random_obs(2, 3, 1, 0)).shape == (2, 3, 3)  # fewer slots padded


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("space", ["ball", "box"])
def test_actions_stay_in_the_action_space(space: str, dims: int) -> None:
    drone = DroneSpec(action_space=space, action_dims=dims, v_min=1.0 if space == "box" else 0.0, v_max=10.0)
    policy = make_policy(drone=drone)
    with torch.no_grad():
        policy.actor.net[-1].weight.mul_(1e4)  # drive the squashing into saturation
        actions = policy(random_obs(8, 9, 8, 4, seed=7))
    assert actions.shape == (8, 9, dims)
    if space == "ball":
        assert actions.norm(dim=-1).max() <= 10.0 * (1 + 1e-6)
        assert actions.norm(dim=-1).max() > 9.0  # saturated, so close to full speed
    else:
        assert actions.min() >= 1.0 and actions.max() <= 10.0


def test_ball_squash_keeps_direction_and_has_a_radial_gradient() -> None:
    space = ActionSpace(kind="ball", dims=3, v_max=10.0)
    x = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1e-4, 0.0, 0.0]], requires_grad=True)
    a = space.squash(x)
    torch.testing.assert_close(a[0], torch.tensor([0.6, 0.8, 0.0]) * 10.0 * torch.tanh(torch.tensor(5.0)))
    assert torch.equal(a[1], torch.zeros(3))
    a.norm(dim=-1)[0].backward()
    assert torch.isfinite(x.grad).all() and x.grad[0].norm() > 0


def test_clip_limits_commands() -> None:
    ball = ActionSpace(kind="ball", dims=2, v_max=10.0)
    clipped = ball.clip(torch.tensor([[30.0, 40.0], [1.0, 2.0]]))
    torch.testing.assert_close(clipped, torch.tensor([[6.0, 8.0], [1.0, 2.0]]))
    box = ActionSpace(kind="box", dims=2, v_max=10.0, v_min=0.0)
    assert torch.equal(box.clip(torch.tensor([[-3.0, 12.0]])), torch.tensor([[0.0, 10.0]]))


def test_concat_critic_needs_its_swarm_size() -> None:
    critic = ConcatCritic(EMBED, 3, [32], action_scale=10.0, num_agents=4)
    assert critic(torch.randn(5, 4, EMBED), torch.randn(5, 4, 3)).shape == (5,)
    with pytest.raises(ValueError, match="built for 4 drones and got 5"):
        critic(torch.randn(5, 5, EMBED), torch.randn(5, 5, 3))


def test_set_critic_works_for_any_swarm_size() -> None:
    critic = SetCritic(EMBED, 2, [32, 32], action_scale=10.0)
    for n in (1, 9, 64):
        assert critic(torch.randn(3, n, EMBED), torch.randn(3, n, 2)).shape == (3,)


def test_lookahead_features_are_the_next_slot_offset_by_hand() -> None:
    # Slot 2 m ahead along x (scale 10 → 0.2); commanding 15 m/s for dt = 0.1 s lands 0.5 m past it.
    features = torch.zeros(1, 1, 12)
    features[0, 0, 3] = 0.2
    actions = torch.tensor([[[15.0, 0.0, 0.0]]])
    got = slot_lookahead(features, actions, dt=0.1, position_scale=10.0, fine_gain=10.0)
    # y = 0.2 − 0.15 = 0.05 (0.5 m): fine copy 0.5 along x (inside its exact range), log(1 + 0.05)
    torch.testing.assert_close(got, torch.tensor([[[0.5, 0.0, 0.0, math.log(1.05)]]]))
    # Landing on the slot zeroes the features; far from it the fine copy is a unit direction.
    land = slot_lookahead(features, torch.tensor([[[20.0, 0.0, 0.0]]]), dt=0.1, position_scale=10.0, fine_gain=10.0)
    torch.testing.assert_close(land, torch.zeros(1, 1, 4))
    features[0, 0, 4] = -3.0  # 30 m away along −y
    far = slot_lookahead(features, torch.zeros(1, 1, 3), dt=0.1, position_scale=10.0, fine_gain=10.0)
    assert far[0, 0, 1].item() == pytest.approx(-0.9978, abs=1e-4) and far[0, 0, :3].norm().item() == pytest.approx(1.0)


def test_lookahead_pads_planar_actions_and_reaches_the_critic() -> None:
    features = torch.zeros(2, 3, 12)
    features[..., 3:6] = torch.tensor([0.1, 0.0, 0.05])
    planar = slot_lookahead(features, torch.full((2, 3, 2), 10.0), dt=0.1, position_scale=10.0, fine_gain=10.0)
    # x: 0.1 − 0.1 = 0; y: 0 − 0.1 = −0.1; z untouched 0.05 → ‖g·y‖ > 1, so a unit direction
    expected = torch.tensor([0.0, -0.1, 0.05]) / math.hypot(0.1, 0.05)
    torch.testing.assert_close(planar[0, 0, :3], expected)
    critic = SetCritic(EMBED, 2, [32, 32], action_scale=10.0, extra_dims=4)
    z = torch.randn(2, 3, EMBED)
    assert not torch.equal(critic(z, torch.zeros(2, 3, 2), planar), critic(z, torch.zeros(2, 3, 2), torch.zeros_like(planar)))


def test_neighbour_lookahead_by_hand() -> None:
    # One neighbour 3 m ahead along x, hovering; the drone commands 10 m/s towards it for dt = 0.1 s:
    # next step it is 2 m ahead, proximity 1 − 2/4 = 0.5 along +x.
    neighbours = torch.zeros(1, 1, 2, 6)
    neighbours[0, 0, 0, 0] = 0.3  # scaled by 10
    neighbours[0, 0, 1, :3] = torch.tensor([0.05, 0.0, 0.0])  # padding: must not count
    mask = torch.tensor([[[True, False]]])
    toward = torch.tensor([[[10.0, 0.0, 0.0]]])
    kwargs = {"dt": 0.1, "position_scale": 10.0, "velocity_scale": 10.0, "reach": 4.0}
    got = neighbour_lookahead(neighbours, mask, toward, **kwargs)
    torch.testing.assert_close(got, torch.tensor([[[0.5, 0.0, 0.0, 0.5]]]))
    # Its own velocity counts: the neighbour flying away at 10 m/s keeps the gap at 3 m.
    fleeing = neighbours.clone()
    fleeing[0, 0, 0, 3] = 1.0
    torch.testing.assert_close(neighbour_lookahead(fleeing, mask, toward, **kwargs), torch.tensor([[[0.25, 0.0, 0.0, 0.25]]]))
    # Flying away, or nobody within reach, gives zeros.
    away = neighbour_lookahead(neighbours, mask, -toward, **kwargs)
    torch.testing.assert_close(away, torch.zeros(1, 1, 4))
    empty = neighbour_lookahead(neighbours[:, :, :0], mask[:, :, :0], toward, **kwargs)
    torch.testing.assert_close(empty, torch.zeros(1, 1, 4))
