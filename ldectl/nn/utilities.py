"""Per-drone utilities over the discrete velocity set, and the greedy policy that flies them.

``UtilityNetwork`` is the network every drone shares in QMIX and VDN: the
observation encoder (GAT or MLP, as LDE-MADDPG's) and an MLP head giving one
value per discrete action, Q_i(o_i, ·). It is feed-forward, like every policy
of this project (pymarl's agents are GRUs): a drone's utilities depend on its
current observation only, so evaluation needs no hidden state.

``GreedyPolicy`` is what an evaluation flies: the argmax of the utilities
mapped through the :class:`~ldectl.nn.discrete.VelocityTable` to commanded
velocities in m/s. It only needs the drone's own observation, so a policy
trained on 9 drones flies 12.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ldectl.nn.actor import ActionSpace
from ldectl.nn.discrete import VelocityTable
from ldectl.nn.encoders import GATEncoder, MLPEncoder
from ldectl.nn.mlp import mlp
from ldectl.sim.types import Observation


def build_utility_encoder(
    kind: str, embed_dim: int, *, gat_layers: int, gat_heads: int, own_velocity: bool, fine_gain: float,
    max_neighbours: int, max_obstacles: int,
) -> nn.Module:
    """The observation encoder of ``kind`` (``gat`` or ``mlp``) with LDE-MADDPG's inputs."""
    if kind == "gat":
        return GATEncoder(embed_dim, layers=gat_layers, heads=gat_heads, own_velocity=own_velocity, fine_gain=fine_gain)
    if kind == "mlp":
        return MLPEncoder(embed_dim, max_neighbours, max_obstacles, own_velocity=own_velocity, fine_gain=fine_gain)
    raise ValueError(f"unknown encoder {kind!r}; use gat or mlp")


class UtilityNetwork(nn.Module):
    """Q_i(o_i, ·): encoder → MLP head with one output per discrete action.

    ``forward(obs: Observation (B, N, …)) -> utilities (B, N, U)``.
    """

    def __init__(self, encoder: nn.Module, embed_dim: int, hidden: Sequence[int], num_actions: int) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = mlp(embed_dim, hidden, num_actions)
        self.num_actions = num_actions

    def forward(self, obs: Observation) -> torch.Tensor:
        return self.head(self.encoder(obs))


class GreedyPolicy(nn.Module):
    """The greedy joint action of per-drone utilities, as commanded velocities.

    ``utilities`` maps an observation (B, N, …) to (B, N, U) (its deterministic
    forward: ROMA's flies its roles' means). ``forward(obs) -> (B, N, A)`` in m/s;
    ``greedy(obs) -> (B, N)`` int64 action indices.
    """

    def __init__(self, utilities: nn.Module, table: VelocityTable, action_space: ActionSpace) -> None:
        super().__init__()
        self.utilities = utilities
        self.register_buffer("table", table.table.clone(), persistent=False)
        self._action_space = action_space

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    def greedy(self, obs: Observation) -> torch.Tensor:
        return self.utilities(obs).argmax(-1)

    def velocities(self, index: torch.Tensor) -> torch.Tensor:
        """Commands (…, A) in m/s of action indices (…)."""
        return self.table[index]

    def forward(self, obs: Observation) -> torch.Tensor:
        return self.velocities(self.greedy(obs))
