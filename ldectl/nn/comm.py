"""Targeted communication among the drones of one environment (TarMAC, Das et al., ICML 2019).

Each round, every drone i sends a signature k_i and a value v_i and asks a
query q_i; receiver i gathers c_i = Σ_j α_ij v_j with
α_ij = softmax_j(q_i·k_j / √d_k) over the senders it may hear, then updates
its hidden state from c_i. Attention runs per environment: the logits are a
(B, N, N) batch of per-environment matrices, so a drone never hears a drone
of another environment (the attention over the flattened B·N drones is
block-diagonal), and a padded drone neither sends nor receives.

:func:`masked_attention` is the one masked softmax-attention step here; a
receiver with no sender at all (every entry of its row masked) gets a zero
message, never NaN.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ldectl.sim.types import Observation

GOAL_OFFSET = slice(6, 9)  # (goal − p_i) / position_scale within the self features


def masked_attention(query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, hears: torch.Tensor) -> torch.Tensor:
    """Soft attention of receivers over senders: ``query (B, N, d_k)``, ``key (B, S, d_k)``, ``value (B, S, d_v)``,
    ``hears (B, N, S)`` bool (receiver i may hear sender j) → messages ``(B, N, d_v)``.

    A row without any True entry gives a zero message: the masked logits are
    filled with a finite −1e9 before the softmax (no −inf − −inf = NaN) and the
    weights are multiplied by the mask after it (MG's fix for all-masked rows).
    """
    logits = query @ key.transpose(-1, -2) / math.sqrt(query.shape[-1])
    logits = logits.masked_fill(~hears, -1e9)
    weights = torch.softmax(logits, dim=-1) * hears.to(logits.dtype)
    return weights @ value


def hearing_mask(
    obs: Observation,
    *,
    position_scale: float,
    radius: float | None,
    self_messages: bool,
    drone_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Who hears whom within each environment: ``(B, N, N)`` bool, [b, i, j] = drone i hears drone j.

    Distances need no absolute positions: every drone of an environment
    observes the same goal point, so p_j − p_i = (g − p_i) − (g − p_j) from the
    goal offsets of the self features, exact in metres after ``position_scale``.
    ``drone_mask (B, N)`` marks real drones; padded ones neither send nor receive.
    """
    b, n = obs.batch_shape
    device = obs.self_features.device
    hears = torch.ones(b, n, n, dtype=torch.bool, device=device)
    if not self_messages:
        hears &= ~torch.eye(n, dtype=torch.bool, device=device)
    if radius is not None:
        goal = obs.self_features[..., GOAL_OFFSET] * position_scale  # (B, N, 3): g − p_i
        distance = torch.cdist(goal, goal)  # ‖p_j − p_i‖
        hears &= distance <= radius
    if drone_mask is not None:
        hears &= drone_mask.unsqueeze(-1) & drone_mask.unsqueeze(-2)
    return hears


class TargetedComm(nn.Module):
    """R rounds of targeted messages on top of per-drone embeddings.

    Round r: k, q = W_k h, W_q h (``key_dim``), v = W_v h (``value_dim``),
    c = :func:`masked_attention`, h ← tanh(z + F_r h + C_r c), z the encoder's
    embedding (the feed-forward update of MG's TarMAC baseline; the paper's
    agents are recurrent). C_r starts at zero, so before training a drone acts
    on its own embedding alone, as the MAPPO actor does.

    ``forward(z (B, N, width), hears (B, N, N)) -> h (B, N, width)``.
    """

    def __init__(self, width: int, rounds: int, key_dim: int, value_dim: int) -> None:
        super().__init__()
        self.rounds = rounds
        self.key = nn.ModuleList(nn.Linear(width, key_dim) for _ in range(rounds))
        self.query = nn.ModuleList(nn.Linear(width, key_dim) for _ in range(rounds))
        self.value = nn.ModuleList(nn.Linear(width, value_dim) for _ in range(rounds))
        self.hidden = nn.ModuleList(nn.Linear(width, width) for _ in range(rounds))
        self.message = nn.ModuleList(nn.Linear(value_dim, width, bias=False) for _ in range(rounds))
        for layer in self.message:
            nn.init.zeros_(layer.weight)

    def forward(self, z: torch.Tensor, hears: torch.Tensor) -> torch.Tensor:
        h = z
        for r in range(self.rounds):
            c = masked_attention(self.query[r](h), self.key[r](h), self.value[r](h), hears)
            h = torch.tanh(z + self.hidden[r](h) + self.message[r](c))
        return h
