"""Mixers: the drones' chosen utilities Q_i and the global state → the team value Q_tot.

``VDNMixer`` sums. ``QMixer`` is QMIX's monotonic mixing network (Rashid et
al. 2018; pymarl's sizes: mixing width 32, two-layer hypernetworks of width
64, an ELU between the layers, a state value V(s) as the last bias):

    Q_tot = |W₂(s)|ᵀ · ELU(Σ_i |w₁(s, i)|·Q_i + b₁(s)) + V(s)

Every weight that multiplies a Q_i passes through |·|, so ∂Q_tot/∂Q_i ≥ 0
everywhere and the greedy joint action is the drones' own greedy actions.

The state (:class:`ldectl.sim.state.GlobalState`) is a set of drone rows and
a set of obstacle rows, not pymarl's flat vector: a shared MLP turns each row
into a token, and the masked means of the drone and obstacle tokens are the
summary s̄ from which b₁, W₂ and V are generated. Drone i's first-layer
weights w₁(s, i) come from its own token beside s̄, so they follow the drone
rather than a slot number: the mixer is invariant to the drones' order and
works for any N and M. A drone whose ``agent_mask`` is False (padding) is in
neither the summary nor the sum, so its Q_i and its state row change nothing.

``forward(q (S, N), state: GlobalState (S, …), agent_mask (S, N) bool) -> (S,)`` for both.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ldectl.nn.mlp import mlp
from ldectl.sim.state import DRONE_STATE_DIM, OBSTACLE_STATE_DIM, GlobalState


def zero_masked(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``values (S, T, …)`` with every row whose ``mask (S, T)`` is False set to 0 (padding may hold anything, even NaN)."""
    keep = mask.reshape(*mask.shape, *([1] * (values.dim() - mask.dim())))
    return torch.where(keep, values, torch.zeros((), dtype=values.dtype, device=values.device))


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values (S, T, F)`` over the rows where ``mask (S, T)`` holds; zeros where none does."""
    count = mask.to(values.dtype).sum(1, keepdim=True).clamp_min(1.0)
    return zero_masked(values, mask).sum(1) / count


class VDNMixer(nn.Module):
    """Q_tot = Σ_i Q_i over the real drones (Sunehag et al. 2018)."""

    def forward(self, q: torch.Tensor, state: GlobalState | None, agent_mask: torch.Tensor) -> torch.Tensor:
        return zero_masked(q, agent_mask).sum(-1)


class StateSummary(nn.Module):
    """Drone and obstacle rows → per-drone tokens (S, N, W) and the pooled summary s̄ (S, 2W)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.drone_token = mlp(DRONE_STATE_DIM, [width], width, activate_output=True)
        self.obstacle_token = mlp(OBSTACLE_STATE_DIM, [width], width, activate_output=True)
        self.width = width

    def forward(self, state: GlobalState, agent_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        drones = self.drone_token(zero_masked(state.drones, agent_mask))
        obstacles = self.obstacle_token(zero_masked(state.obstacles, state.obstacle_mask))
        summary = torch.cat([masked_mean(drones, agent_mask), masked_mean(obstacles, state.obstacle_mask)], dim=-1)
        return drones, summary


class QMixer(nn.Module):
    """QMIX's monotonic mixer over the pooled global state (see the module docstring)."""

    def __init__(self, mixing_embed_dim: int = 32, hypernet_embed: int = 64, state_embed: int = 64) -> None:
        super().__init__()
        self.summary = StateSummary(state_embed)
        pooled = 2 * state_embed
        self.embed_dim = mixing_embed_dim
        self.hyper_w1 = mlp(state_embed + pooled, [hypernet_embed], mixing_embed_dim)
        self.hyper_b1 = nn.Linear(pooled, mixing_embed_dim)
        self.hyper_w2 = mlp(pooled, [hypernet_embed], mixing_embed_dim)
        self.value = mlp(pooled, [mixing_embed_dim], 1)

    def forward(self, q: torch.Tensor, state: GlobalState, agent_mask: torch.Tensor) -> torch.Tensor:
        tokens, summary = self.summary(state, agent_mask)
        n = q.shape[-1]
        per_drone = torch.cat([tokens, summary.unsqueeze(1).expand(-1, n, -1)], dim=-1)
        w1 = self.hyper_w1(per_drone).abs()  # (S, N, E)
        hidden = F.elu(zero_masked(zero_masked(q, agent_mask).unsqueeze(-1) * w1, agent_mask).sum(1) + self.hyper_b1(summary))
        w2 = self.hyper_w2(summary).abs()  # (S, E)
        return (hidden * w2).sum(-1) + self.value(summary).squeeze(-1)
