"""Critics of the MADDPG family: global Q_g (set or concat) and local Q_l (paper §III-D).

Each critic takes embeddings from a critic encoder and actions in m/s; it
divides actions by ``action_scale`` (v_max) itself, so its inputs are O(1).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ldectl.nn.mlp import mlp


class SetCritic(nn.Module):
    """Permutation-invariant global critic for any N (ours, the default, SPEC §11).

    Q_g = ρ(mean_i φ([z_i, a_i / v_max])), φ the first hidden layer shared by
    all drones, ρ the remaining hidden layers and a scalar output.

    ``forward(z (B, N, embed_dim), actions (B, N, A)) -> (B,)``.
    """

    def __init__(self, embed_dim: int, action_dims: int, hidden: Sequence[int], action_scale: float) -> None:
        super().__init__()
        self.per_drone = mlp(embed_dim + action_dims, [], hidden[0], activate_output=True)
        self.head = mlp(hidden[0], hidden[1:], 1)
        self.action_scale = action_scale

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        per_drone = self.per_drone(torch.cat([z, actions / self.action_scale], dim=-1))
        return self.head(per_drone.mean(dim=1)).squeeze(-1)


class ConcatCritic(nn.Module):
    """The paper's global critic (eq. 11–12): an MLP on all embeddings and actions, fixed N.

    ``forward(z (B, N, embed_dim), actions (B, N, A)) -> (B,)``; N must equal ``num_agents``.
    """

    def __init__(self, embed_dim: int, action_dims: int, hidden: Sequence[int], action_scale: float, num_agents: int) -> None:
        super().__init__()
        self.net = mlp(num_agents * (embed_dim + action_dims), hidden, 1)
        self.num_agents = num_agents
        self.action_scale = action_scale

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        b, n, _ = z.shape
        if n != self.num_agents:
            raise ValueError(
                f"the concat critic was built for {self.num_agents} drones and got {n}; "
                "use global_critic: set for other swarm sizes"
            )
        joint = torch.cat([z.reshape(b, -1), (actions / self.action_scale).reshape(b, -1)], dim=-1)
        return self.net(joint).squeeze(-1)


class LocalCritic(nn.Module):
    """Q_l(z_i, a_i, z̄), z̄ the swarm's mean embedding (paper eq. 14–17); shared by all drones.

    ``forward(z (B, N, embed_dim), actions (B, N, A)) -> (B, N)``.
    """

    def __init__(self, embed_dim: int, action_dims: int, hidden: Sequence[int], action_scale: float) -> None:
        super().__init__()
        self.net = mlp(2 * embed_dim + action_dims, hidden, 1)
        self.action_scale = action_scale

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        context = z.mean(dim=1, keepdim=True).expand_as(z)
        return self.net(torch.cat([z, actions / self.action_scale, context], dim=-1)).squeeze(-1)
