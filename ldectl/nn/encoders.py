"""Observation encoders: one drone's padded, masked observation → its embedding z_i.

``GATEncoder`` is LDE-MADDPG's state feature learning network (paper eq. 7–10,
docs/learners.md#lde-maddpg) plus the two parts docs/learners.md#lde-maddpg adds: an obstacle encoder and a self
encoder, joined by a linear layer into z_i ∈ R^{embed_dim}. ``MLPEncoder`` is
plain MADDPG's flat padded observation through an MLP (docs/learners.md).

Both are shared by all drones and act on ``(B, N, …)`` tensors from
:class:`ldectl.sim.types.Observation`; ``GATEncoder`` is invariant to the
order and the amount of padding of neighbour and obstacle slots, and works
for any N, K and M (zero included). Entries whose mask is False are replaced
by zeros before anything reads them, so padding may hold any value, even NaN.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ldectl.nn.mlp import mlp
from ldectl.nn.stacked import Dense, is_stacked
from ldectl.sim.types import NEIGHBOUR_DIM, OBSTACLE_DIM, SELF_DIM, Observation

LEAKY_SLOPE = 0.2  # negative slope of the attention logits' LeakyReLU (the usual GAT value, ours)


SELF_INPUT_DIM = SELF_DIM + 5  # two offsets gain a log-distance each, the slot offset a fine copy (see compress_self_features)


def compress_self_features(self_features: torch.Tensor, own_velocity: bool, fine_gain: float) -> torch.Tensor:
    """(…, 12) self features → (…, 17) network input with bounded offsets.

    With ``own_velocity`` False the drone's own velocity is zeroed: under
    first-order dynamics it is only the previous command, not state, and a
    policy that reads it can latch onto "keep flying the way I flew".

    The slot and goal offsets are scaled by r_sense, so at spawn they are
    ~15 long and would saturate the first layer. Each offset x becomes
    x / max(1, ‖x‖) (exact within one sensing radius, a unit direction beyond)
    followed by log(1 + ‖x‖), keeping fine resolution near the slot and a
    bounded, monotone code of distance far from it. The slot offset also
    comes as a fine copy, g·x / max(1, ‖g·x‖) (g = ``fine_gain``, the
    algorithm spec's ``slot_fine_gain``): exact within position_scale / g of
    the slot, where stopping is decided, and a unit direction beyond. Under
    first-order dynamics, v_max times this copy is the command that lands on
    the slot in one step, so the actor can learn stopping as a nearly linear
    map (ours). Velocity and scaled position (already within [−1, 1]) pass
    through.
    """
    velocity, slot, goal, position = self_features.split(3, dim=-1)
    parts = [velocity if own_velocity else torch.zeros_like(velocity)]
    for offset in (slot, goal):
        norm = offset.norm(dim=-1, keepdim=True)
        parts += [offset / norm.clamp_min(1.0), torch.log1p(norm)]
        if offset is slot:
            parts.append(fine_copy(offset, fine_gain))
    parts.append(position)
    return torch.cat(parts, dim=-1)


def fine_copy(offset: torch.Tensor, gain: float) -> torch.Tensor:
    """g·x / max(1, ‖g·x‖) over the last axis: exact within 1/g of zero, a unit direction beyond."""
    fine = offset * gain
    return fine / fine.norm(dim=-1, keepdim=True).clamp_min(1.0)


def _masked(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``values (..., S, F)`` with every slot whose ``mask (..., S)`` is False set to 0."""
    return torch.where(mask.unsqueeze(-1), values, torch.zeros((), dtype=values.dtype, device=values.device))


def _members(parameter: torch.Tensor, plain_dims: int) -> int | None:
    """G when ``parameter`` is stacked (see :mod:`ldectl.nn.stacked`), None when plain."""
    return parameter.shape[0] if is_stacked(parameter, plain_dims) else None


def _contiguous_grad(t: torch.Tensor) -> torch.Tensor:
    """Make the gradient that reaches ``t`` contiguous (when one will): the CPU kernels of the
    element-wise backward passes run many times slower on a permuted gradient than on a contiguous one."""
    if t.requires_grad:
        t.register_hook(torch.Tensor.contiguous)
    return t


def _grouped(x: torch.Tensor, g: int | None, keep: int) -> torch.Tensor:
    """``x`` as (G, rows, *last ``keep`` dims): the member dimension first (1 for a plain module), the rest flattened."""
    lead = x.shape[: x.dim() - keep]
    rows = math.prod(lead[1:]) if g is not None else math.prod(lead)
    return x.reshape(g or 1, rows, *x.shape[x.dim() - keep:])


class GraphAttentionLayer(nn.Module):
    """One multi-head graph-attention layer (paper eq. 8–9) on small dense graphs.

    Every valid node j updates from all valid nodes k of its graph, itself
    included: h_j' = ELU(‖_heads Σ_k α_jk W h_k + b), with
    α_jk = softmax_k LeakyReLU(aᵀ[W h_j ‖ W h_k]). The score splits into a
    receiver and a sender part, so the (T × T) logits cost one broadcast add.

    ``attend(x (G, T, S, in_dim), node_mask (G, T, S) bool) -> (G, S, H, T, D)``
    works node-major: the member dimension first (G = 1 for a plain layer),
    then node t of every one of the S graphs. ``forward(h (S, T, in_dim),
    node_mask (S, T)) -> (S, T, H·D)`` (with a leading G when stacked) is the
    same layer on graph-major tensors. Each graph needs at least one valid
    node (the caller's self node); rows of invalid nodes are computed but
    meaningless and never influence valid ones.

    Layout and cost (ours; the function is the paper's). Node-major input
    makes the projection W h + b one product whose rows are already the
    (node, graph) order the aggregation reads, and puts the senders first in
    the logits (T_k, …, T_j): the softmax over senders then runs over whole
    planes, about five times faster on a CPU than over a short inner axis.
    The layer bias rides on the projection: Σ_k α_jk (W h_k + b) =
    Σ_k α_jk W h_k + b because the α_jk sum to one. The scores are read from h
    through the folded rows aᵀW, and an invalid sender's score is −∞ before
    the logits are formed, so no mask pass over them is needed.
    """

    def __init__(self, in_dim: int, head_dim: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        self.linear = Dense(in_dim, heads * head_dim, bias=False)
        self.att_receiver = nn.Parameter(torch.empty(heads, 1, head_dim))  # a's first half, one row per head
        self.att_sender = nn.Parameter(torch.empty(heads, 1, head_dim))  # a's second half
        self.bias = nn.Parameter(torch.zeros(heads * head_dim))
        for p in (self.att_receiver, self.att_sender):
            nn.init.xavier_uniform_(p.view(heads, head_dim))

    @property
    def out_dim(self) -> int:
        return self.heads * self.head_dim

    def _grouped_params(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """W (G, H·D, in), b (G, 1, H·D) and the score rows aᵀW (G, 2H, in): receivers, then senders.

        aᵀW is the product of each half of a, laid out block-diagonally (G, 2H, H·D), with W: grouped products
        and an indexed write only, no reduction, so that a member's gradient does not depend on G."""
        h, d = self.heads, self.head_dim
        weight = self.linear.weight if self.linear.weight.dim() == 3 else self.linear.weight.unsqueeze(0)
        g = weight.shape[0]
        bias = self.bias.view(g, 1, h * d)
        halves = torch.stack([self.att_receiver, self.att_sender], dim=-4).view(g, 2, h, d)
        blocks = halves.new_zeros(g, 2, h, h, d)
        heads = torch.arange(h, device=halves.device)
        blocks[:, :, heads, heads] = halves
        return weight, bias, torch.bmm(blocks.view(g, 2 * h, h * d), weight)

    def attend(self, x: torch.Tensor, node_mask: torch.Tensor, receivers: slice | None = None) -> torch.Tensor:
        """``x (G, T, S, in)``, ``node_mask (G, T, S)`` → ``(G, S, H, T′, D)``, the output of the receivers
        ``receivers`` selects (all T by default): a final layer computes only the nodes it pools."""
        g, t, s, in_dim = x.shape
        heads, d = self.heads, self.head_dim
        weight, bias, score_rows = self._grouped_params()
        rows = x.reshape(g, t * s, in_dim)
        projected = torch.baddbmm(bias, rows, weight.transpose(1, 2)).view(g, t, s * heads, d)  # W h + b
        scores = torch.bmm(rows, score_rows.transpose(1, 2)).view(g, t, s, 2, heads)
        receiver = scores[:, :, :, 0].permute(0, 2, 3, 1)  # (G, S, H, T_j)
        if receivers is not None:
            receiver = receiver[..., receivers]
        sender = scores[:, :, :, 1].masked_fill(~node_mask.unsqueeze(-1), float("-inf"))  # (G, T_k, S, H)
        logits = F.leaky_relu(sender.unsqueeze(-1) + receiver.unsqueeze(1), LEAKY_SLOPE)  # (G, T_k, S, H, T_j)
        alpha = torch.softmax(logits, dim=1)  # α_jk, normalised over senders k
        tj = alpha.shape[-1]
        _contiguous_grad(alpha)
        # one grouped product per member: (S·H graphs-heads) × [α_·jᵀ (T_j × T_k) · values (T_k × D)]
        pairs = zip(alpha.unbind(0), projected.unbind(0), strict=True) if g > 1 else [(alpha.squeeze(0), projected.squeeze(0))]
        outs = [torch.bmm(a.view(t, s * heads, tj).permute(1, 2, 0), v.transpose(0, 1)) for a, v in pairs]
        out = outs[0].unsqueeze(0) if g == 1 else torch.stack(outs)
        return F.elu(out.view(g, s, heads, tj, d))

    def forward(self, h: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        g = _members(self.bias, 1)
        lead, t = h.shape[:-2], h.shape[-2]
        x = _grouped(h, g, 2).transpose(1, 2).contiguous()
        out = self.attend(x, _grouped(node_mask, g, 1).transpose(1, 2))
        return out.transpose(-2, -3).reshape(*lead, t, self.out_dim)


class NeighbourGAT(nn.Module):
    """Graph attention over each drone's neighbourhood, mean-pooled (paper eq. 7–10).

    Drone i's graph is its star of K+1 nodes: itself with features
    [0, v_i] and each observed neighbour j with [p_j − p_i, v_j] (eq. 7),
    all relative to i. The paper leaves the edge set open; here every valid
    node of the star attends to every valid node (i's neighbours are all
    within its sensing range, so at most 2·r_sense apart), which is eq. 8–9
    on a per-drone local graph. All B·N stars are batched as (B·N, K+1, ·)
    tensors, and layers ≥ 2 update the same K+1 tokens of the local star,
    not the neighbours' own stars. The output mean-pools the final features
    of the *neighbour* nodes only (eq. 10 sums over N_i); a drone with no
    neighbour gets zeros, and its own state reaches z_i through the self
    encoder. Attention costs B·N·heads·(K+1)² logits per layer.

    ``forward(self_velocity (B, N, 3), neighbours (B, N, K, 6), mask (B, N, K)) -> (B, N, out_dim)``
    (each with a leading G when stacked).
    """

    def __init__(self, width: int, layers: int, heads: int) -> None:
        super().__init__()
        head_dim = math.ceil(width / heads)
        dims = [NEIGHBOUR_DIM] + [heads * head_dim] * layers
        self.layers = nn.ModuleList(GraphAttentionLayer(d, head_dim, heads) for d in dims[:-1])
        self.out_dim = heads * head_dim

    def forward(self, self_velocity: torch.Tensor, neighbours: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        g = _members(self.layers[0].bias, 1)
        lead = mask.shape[:-1]
        self_node = torch.cat([torch.zeros_like(self_velocity), self_velocity], dim=-1)
        nodes = torch.cat([self_node.unsqueeze(-2), _masked(neighbours, mask)], dim=-2)
        node_mask = torch.cat([torch.ones((*lead, 1), dtype=torch.bool, device=mask.device), mask], dim=-1)
        # node-major (G, K+1, S, ·): node t of every star together (see GraphAttentionLayer)
        x = _grouped(nodes, g, 2).transpose(1, 2).contiguous()
        node_mask = _grouped(node_mask, g, 1).transpose(1, 2)
        *inner, last = self.layers
        for layer in inner:
            out = _contiguous_grad(layer.attend(x, node_mask))  # (G, S, H, K+1, D)
            x = out.permute(0, 3, 1, 2, 4).reshape(*x.shape[:3], self.out_dim)
        out = last.attend(x, node_mask, receivers=slice(1, None))  # (G, S, H, K, D): the neighbour nodes only
        # mean over the neighbours: masked rows summed (a 0/1 product is exact), over their count
        count = mask.sum(-1, keepdim=True).clamp_min(1).to(out.dtype)
        present = node_mask[:, 1:].transpose(1, 2)[:, :, None, :, None].to(out.dtype)
        pooled = (out * present).sum(-2) / _grouped(count, g, 1).unsqueeze(-1)
        return pooled.reshape(*lead, self.out_dim)


class ObstacleEncoder(nn.Module):
    """Multi-head attention pooling over a drone's observed obstacles (ours, docs/learners.md#lde-maddpg).

    Each obstacle token [p_k − p_i, v_k, r_k] goes through a shared MLP; a
    linear score per head weights the valid tokens (softmax over the drone's
    obstacles), so the nearest or fastest-closing obstacle can dominate. A
    drone that sees no obstacle gets zeros.

    ``forward(obstacles (B, N, M, 7), mask (B, N, M)) -> (B, N, out_dim)`` (with a leading G when stacked).
    """

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, math.ceil(width / heads)
        self.out_dim = self.heads * self.head_dim
        self.token = mlp(OBSTACLE_DIM, [self.out_dim], self.out_dim, activate_output=True)
        self.score = Dense(self.out_dim, heads)

    def forward(self, obstacles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        tokens = self.token(_masked(obstacles, mask))  # (…, M, W)
        seen = mask.any(-1, keepdim=True)  # (…, 1)
        # A drone with no obstacle softmaxes over its (zeroed) padding instead of
        # over nothing, which would give NaN; its result is replaced by zeros.
        keys = mask | ~seen
        logits = self.score(tokens).masked_fill(~keys.unsqueeze(-1), float("-inf"))
        weights = torch.softmax(logits, dim=-2)  # (…, M, H)
        values = tokens.unflatten(-1, (self.heads, self.head_dim))
        pooled = (weights.unsqueeze(-1) * values).sum(-3).flatten(-2)
        return torch.where(seen, pooled, torch.zeros((), dtype=pooled.dtype, device=pooled.device))


class SelfEncoder(nn.Module):
    """MLP over a drone's own features (velocity, slot and goal offsets, scaled position).

    ``forward(self_features (B, N, 12)) -> (B, N, out_dim)``.
    """

    def __init__(self, width: int, own_velocity: bool, fine_gain: float) -> None:
        super().__init__()
        self.net = mlp(SELF_INPUT_DIM, [width], width, activate_output=True)
        self.out_dim = width
        self.own_velocity = own_velocity
        self.fine_gain = fine_gain

    def forward(self, self_features: torch.Tensor) -> torch.Tensor:
        return self.net(compress_self_features(self_features, self.own_velocity, self.fine_gain))


class GATEncoder(nn.Module):
    """LDE-MADDPG's encoder: [self MLP, neighbour GAT, obstacle pooling] → linear → z_i.

    ``forward(obs: Observation) -> z (B, N, embed_dim)``; each part is ``width``
    wide (default ``embed_dim``, rounded up to a multiple of ``heads``).
    """

    def __init__(
        self, embed_dim: int, layers: int, heads: int, width: int | None = None, own_velocity: bool = True,
        *, fine_gain: float,
    ) -> None:
        super().__init__()
        width = width or embed_dim
        self.own_velocity = own_velocity
        self.self_encoder = SelfEncoder(width, own_velocity, fine_gain)
        self.neighbour_encoder = NeighbourGAT(width, layers, heads)
        self.obstacle_encoder = ObstacleEncoder(width, heads)
        parts = self.self_encoder.out_dim + self.neighbour_encoder.out_dim + self.obstacle_encoder.out_dim
        self.join = Dense(parts, embed_dim)
        self.embed_dim = embed_dim

    def forward(self, obs: Observation) -> torch.Tensor:
        own = self.self_encoder(obs.self_features)
        velocity = obs.self_features[..., 0:3]
        if not self.own_velocity:
            velocity = torch.zeros_like(velocity)
        neighbourhood = self.neighbour_encoder(velocity, obs.neighbours, obs.neighbour_mask)
        obstacles = self.obstacle_encoder(obs.obstacles, obs.obstacle_mask)
        return self.join(torch.cat([own, neighbourhood, obstacles], dim=-1))


def _fit_slots(values: torch.Tensor, mask: torch.Tensor, slots: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad ``values (…, S, F)`` / ``mask (…, S)`` with empty slots, or keep the first ``slots``.

    Slots are sorted nearest first, so truncation keeps the nearest entries.
    """
    have = values.shape[-2]
    if have >= slots:
        return values[..., :slots, :], mask[..., :slots]
    values = torch.cat([values, values.new_zeros((*values.shape[:-2], slots - have, values.shape[-1]))], dim=-2)
    mask = torch.cat([mask, mask.new_zeros((*mask.shape[:-1], slots - have))], dim=-1)
    return values, mask


class MLPEncoder(nn.Module):
    """Plain MADDPG's encoder: the flat padded observation through an MLP (docs/learners.md).

    Input per drone: compressed self (17) + K·6 neighbour features + K mask bits + M·7
    obstacle features + M mask bits, masked slots zeroed; K and M are fixed
    at construction. An observation with other padding is fitted to them
    (extra empty slots appended, or only the K / M nearest kept), so a
    checkpoint still runs under another K or M, with less information.

    ``forward(obs: Observation) -> z (B, N, embed_dim)``.
    """

    def __init__(
        self, embed_dim: int, max_neighbours: int, max_obstacles: int, hidden: tuple[int, ...] | None = None,
        own_velocity: bool = True, *, fine_gain: float,
    ) -> None:
        super().__init__()
        self.own_velocity = own_velocity
        self.fine_gain = fine_gain
        self.max_neighbours, self.max_obstacles = max_neighbours, max_obstacles
        in_dim = SELF_INPUT_DIM + max_neighbours * (NEIGHBOUR_DIM + 1) + max_obstacles * (OBSTACLE_DIM + 1)
        self.net = mlp(in_dim, hidden if hidden is not None else (2 * embed_dim,), embed_dim)
        self.embed_dim = embed_dim

    def forward(self, obs: Observation) -> torch.Tensor:
        neighbours, neighbour_mask = _fit_slots(obs.neighbours, obs.neighbour_mask, self.max_neighbours)
        obstacles, obstacle_mask = _fit_slots(obs.obstacles, obs.obstacle_mask, self.max_obstacles)
        dtype = obs.self_features.dtype
        flat = torch.cat(
            [
                compress_self_features(obs.self_features, self.own_velocity, self.fine_gain),
                _masked(neighbours, neighbour_mask).flatten(-2),
                neighbour_mask.to(dtype),
                _masked(obstacles, obstacle_mask).flatten(-2),
                obstacle_mask.to(dtype),
            ],
            dim=-1,
        )
        return self.net(flat)
