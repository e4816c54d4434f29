"""The faster update computes what the previous one did, up to float rounding (tolerances stated here).

Each reference below is the previous formulation written out inline: the
graph-attention layer with its (graphs, heads, T_k, T_j) logits, masked
``torch.softmax`` over a short inner axis and the bias added after the
aggregation; the critics' first layer on the concatenated input; clipping by
``clip_grad_norm_`` and the unfused Adam. The new code sums in another order
(node-major softmax over whole planes, the bias folded through the α that sum
to one, block-wise first layers, one norm per member over all gradients, the
fused Adam kernel), so results agree to rounding, not bit for bit:

- forward outputs within 1e-5 absolute (they are O(1));
- each gradient within 1e-5 of the largest gradient entry of its network;
- one Adam step within 1e-6 relative (the moments differ in the last bit).
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from ldectl.algos.stacked_adam import clip_members, stacked_adam
from ldectl.nn.critics import ConcatCritic, LocalCritic, SetCritic
from ldectl.nn.encoders import LEAKY_SLOPE, GATEncoder, compress_self_features
from ldectl.nn.stacked import stack_members
from ldectl.sim.types import Observation
from ldectl.specs.experiment import LdeMaddpgSpec

pytestmark = pytest.mark.usefixtures("one_thread")
FORWARD_ATOL = 1e-5
GRADIENT_TOL = 1e-5  # of the largest gradient entry of the network


FINE_GAIN = LdeMaddpgSpec().slot_fine_gain

def observation(b: int, n: int, k: int, m: int, seed: int) -> Observation:
    g = torch.Generator().manual_seed(seed)
    neighbour_mask = torch.rand(b, n, k, generator=g) < 0.8
    obstacle_mask = torch.rand(b, n, m, generator=g) < 0.5
    return Observation(
        self_features=torch.randn(b, n, 12, generator=g), neighbours=torch.randn(b, n, k, 6, generator=g),
        neighbour_mask=neighbour_mask, obstacles=torch.randn(b, n, m, 7, generator=g), obstacle_mask=obstacle_mask,
    )


def _masked(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return torch.where(mask.unsqueeze(-1), values, torch.zeros((), dtype=values.dtype))


def reference_gat_layer(layer, h: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """The previous GraphAttentionLayer.forward: (S, T, in), (S, T) → (S, T, H·D)."""
    s, t, _ = h.shape
    heads, d = layer.heads, layer.head_dim
    wh = F.linear(h, layer.linear.weight)
    score = torch.cat([torch.block_diag(*layer.att_receiver), torch.block_diag(*layer.att_sender)], dim=0)
    receiver, sender = (wh @ score.T).transpose(1, 2).split(heads, dim=1)
    logits = F.leaky_relu(sender.unsqueeze(-1) + receiver.unsqueeze(-2), LEAKY_SLOPE)
    logits = logits.masked_fill(~node_mask[:, None, :, None], float("-inf"))
    alpha = torch.softmax(logits, dim=-2)
    values = wh.view(s, t, heads, d).transpose(1, 2).contiguous()
    out = alpha.transpose(-1, -2) @ values
    return F.elu(out.transpose(1, 2).reshape(s, t, heads * d) + layer.bias)


def reference_encoder(encoder: GATEncoder, obs: Observation) -> torch.Tensor:
    """The previous GATEncoder with the previous neighbour GAT and obstacle pooling."""
    own = encoder.self_encoder.net(compress_self_features(obs.self_features, encoder.own_velocity,
                                                          encoder.self_encoder.fine_gain))
    velocity = obs.self_features[..., 0:3] * (1.0 if encoder.own_velocity else 0.0)
    gat = encoder.neighbour_encoder
    b, n, k, f = obs.neighbours.shape
    self_node = torch.cat([torch.zeros_like(velocity), velocity], dim=-1)
    nodes = torch.cat([self_node.unsqueeze(2), _masked(obs.neighbours, obs.neighbour_mask)], dim=2).reshape(b * n, k + 1, f)
    node_mask = torch.cat([torch.ones(b, n, 1, dtype=torch.bool), obs.neighbour_mask], dim=2).reshape(b * n, k + 1)
    h = nodes
    for layer in gat.layers:
        h = reference_gat_layer(layer, h, node_mask)
    h = h.view(b, n, k + 1, gat.out_dim)[:, :, 1:]
    count = obs.neighbour_mask.sum(-1, keepdim=True).clamp_min(1).to(h.dtype)
    neighbourhood = _masked(h, obs.neighbour_mask).sum(2) / count
    ob = encoder.obstacle_encoder
    m = obs.obstacles.shape[2]
    tokens = ob.token(_masked(obs.obstacles, obs.obstacle_mask))
    seen = obs.obstacle_mask.any(-1, keepdim=True)
    logits = ob.score(tokens).masked_fill(~(obs.obstacle_mask | ~seen).unsqueeze(-1), float("-inf"))
    weights = torch.softmax(logits, dim=2)
    pooled = (weights.unsqueeze(-1) * tokens.view(b, n, m, ob.heads, ob.head_dim)).sum(2).reshape(b, n, ob.out_dim)
    obstacles = torch.where(seen, pooled, torch.zeros(()))
    return encoder.join(torch.cat([own, neighbourhood, obstacles], dim=-1))


def assert_gradients_close(module: torch.nn.Module, new: torch.Tensor, old: torch.Tensor, upstream: torch.Tensor) -> None:
    params = list(module.parameters())
    g_new = torch.autograd.grad(new, params, upstream)
    g_old = torch.autograd.grad(old, params, upstream)
    scale = max(float(g.abs().max()) for g in g_old)
    for (name, _), a, b in zip(module.named_parameters(), g_new, g_old, strict=True):
        assert float((a - b).abs().max()) <= GRADIENT_TOL * scale, name


@pytest.mark.parametrize(("layers", "heads", "k"), [(2, 4, 8), (1, 2, 3), (3, 1, 5)])
def test_the_encoder_matches_the_previous_formulation(layers: int, heads: int, k: int) -> None:
    torch.manual_seed(layers * 10 + heads)
    encoder = GATEncoder(32, layers=layers, heads=heads, own_velocity=True, fine_gain=FINE_GAIN)
    obs = observation(24, 9, k, 4, seed=k)
    new, old = encoder(obs), reference_encoder(encoder, obs)
    torch.testing.assert_close(new, old, atol=FORWARD_ATOL, rtol=0)
    assert_gradients_close(encoder, new, old, torch.randn_like(new))
    # and member g of a stack is that encoder, bit for bit
    other = GATEncoder(32, layers=layers, heads=heads, own_velocity=True, fine_gain=FINE_GAIN)
    stacked = stack_members([other, encoder])
    both = Observation(**{name: torch.stack([t, t]) for name, t in obs.tensors().items()})
    with torch.no_grad():
        assert torch.equal(stacked(both)[1], encoder(obs))


def reference_critic(critic: torch.nn.Module, z: torch.Tensor, actions: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
    """The previous critics: their first layer on the concatenated input."""
    joined = torch.cat([actions / critic.action_scale, extra], dim=-1)
    if isinstance(critic, SetCritic):
        return critic.head(critic.per_drone(torch.cat([z, joined], dim=-1)).mean(dim=1)).squeeze(-1)
    if isinstance(critic, LocalCritic):
        context = z.mean(dim=1, keepdim=True).expand_as(z)
        return critic.net(torch.cat([z, joined, context], dim=-1)).squeeze(-1)
    b = z.shape[0]
    return critic.net(torch.cat([z.reshape(b, -1), joined.reshape(b, -1)], dim=-1)).squeeze(-1)


@pytest.mark.parametrize("kind", [SetCritic, LocalCritic, ConcatCritic])
def test_critics_match_their_concatenated_first_layer(kind: type) -> None:
    torch.manual_seed(3)
    b, n, e = 32, 9, 8
    critic = (ConcatCritic(16, 3, [64, 32], 10.0, n, e) if kind is ConcatCritic else kind(16, 3, [64, 32], 10.0, e))
    z = torch.randn(b, n, 16, requires_grad=True)
    actions, extra = torch.randn(b, n, 3) * 5, torch.randn(b, n, e)
    new, old = critic(z, actions, extra), reference_critic(critic, z, actions, extra)
    torch.testing.assert_close(new, old, atol=FORWARD_ATOL, rtol=0)
    assert_gradients_close(critic, new, old, torch.randn_like(new))
    gz_new, gz_old = (torch.autograd.grad(q.sum(), z)[0]
                      for q in (critic(z, actions, extra), reference_critic(critic, z, actions, extra)))
    torch.testing.assert_close(gz_new, gz_old, atol=GRADIENT_TOL * float(gz_old.abs().max()), rtol=0)


def test_clipping_and_the_fused_adam_step_match_clip_grad_norm_and_adam_per_member() -> None:
    torch.manual_seed(0)
    shapes = [(16, 8), (16,), (1, 16), (1,)]
    members = [[torch.randn(s) for s in shapes] for _ in range(3)]
    grads = [[torch.randn(s) * (g + 1) * 4 for s in shapes] for g in range(3)]
    stacked = [torch.nn.Parameter(torch.stack([m[i] for m in members])) for i in range(len(shapes))]
    stacked_grads = [torch.stack([g[i] for g in grads]) for i in range(len(shapes))]
    norms = clip_members(stacked_grads, 3, max_norm=5.0)
    for p, g in zip(stacked, stacked_grads, strict=True):
        p.grad = g
    stacked_adam(stacked, lr=1e-2).step()
    for m in range(3):
        plain = [torch.nn.Parameter(t.clone()) for t in members[m]]
        for p, g in zip(plain, grads[m], strict=True):
            p.grad = g.clone()
        norm = torch.nn.utils.clip_grad_norm_(plain, 5.0)
        assert math.isclose(float(norms[m]), float(norm), rel_tol=1e-6)
        torch.optim.Adam(plain, lr=1e-2, foreach=False).step()
        for p, s in zip(plain, stacked, strict=True):
            torch.testing.assert_close(s.detach()[m], p.detach(), rtol=1e-6, atol=1e-7)
