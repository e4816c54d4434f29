"""Per-drone utilities over the discrete velocity set, and the greedy policy that flies them.

``UtilityNetwork`` is the network every drone shares in QMIX and VDN: the
observation encoder (GAT or MLP, as LDE-MADDPG's) and an MLP head giving one
value per discrete action, Q_i(o_i, ·). It is feed-forward, like every policy
of this project (pymarl's agents are GRUs): a drone's utilities depend on its
current observation only, so evaluation needs no hidden state.

With ``lookahead`` (ours, the discrete counterpart of the MADDPG family's
critic lookahead) the utilities also read, for every action a, where a takes
the drone one step ahead under first-order dynamics (:class:`ActionLookahead`):
Q_i(o_i, a) = head(h_i)_a + c(h_i)·φ(o_i, a), with h_i the head's last hidden
layer and c a linear map. The term is linear in the features, so "this
command brings me closer" or "this command closes in on a neighbour" is one
learnt weight for all 53 actions instead of a separate lesson per output.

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
from ldectl.nn.critics import LOOKAHEAD_DIMS, neighbour_lookahead, slot_lookahead
from ldectl.nn.discrete import VelocityTable
from ldectl.nn.encoders import GATEncoder, MLPEncoder
from ldectl.nn.mlp import mlp
from ldectl.sim.types import SLOT_OFFSET, Observation

UTILITY_LOOKAHEAD_DIMS = {"progress": 1, **LOOKAHEAD_DIMS}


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


class ActionLookahead(nn.Module):
    """φ(o, a) (B, N, U, F) for every discrete action a, the parts of ``parts`` in order:

    - ``progress`` (1): how much closer to the slot a takes the drone in one
      step, (‖x‖ − ‖x − dt·v_a‖) / (dt·s_max), s_max the set's top speed: 1 for
      a full-speed step straight at a far slot, whatever the distance;
    - ``slot`` (4): the slot offset one step ahead, x − dt·v_a, as a fine copy
      and a log-distance (the MADDPG family's critic feature);
    - ``neighbours`` (4): where the sensed neighbours will be relative to the
      drone, proximity-weighted within ``reach`` metres (likewise);

    see :mod:`ldectl.nn.critics`. The time step is a buffer of the module, so a
    policy restored from a checkpoint uses the one it was trained with.
    """

    def __init__(
        self, commands: torch.Tensor, parts: Sequence[str], *, dt: float, position_scale: float, velocity_scale: float,
        fine_gain: float, reach: float,
    ) -> None:
        super().__init__()
        self.parts = tuple(parts)
        self.register_buffer("commands", commands.clone(), persistent=False)  # (U, A) m/s
        self.register_buffer("dt", torch.tensor(float(dt), dtype=torch.float64))  # exact, like the spec's value
        self.position_scale, self.velocity_scale = position_scale, velocity_scale
        self.fine_gain, self.reach = fine_gain, reach

    @property
    def dims(self) -> int:
        return sum(UTILITY_LOOKAHEAD_DIMS[part] for part in self.parts)

    def forward(self, obs: Observation) -> torch.Tensor:
        b, n = obs.batch_shape
        commands = self.commands.to(obs.self_features.dtype).expand(b, n, *self.commands.shape)  # (B, N, U, A)
        dt = float(self.dt)
        features = []
        for part in self.parts:
            if part == "progress":
                offset = obs.self_features[..., SLOT_OFFSET].unsqueeze(-2)  # (B, N, 1, 3), position-scale units
                step = torch.nn.functional.pad(commands, (0, 3 - commands.shape[-1])) * (dt / self.position_scale)
                top = float(self.commands.norm(dim=-1).max()) * dt / self.position_scale
                closer = offset.norm(dim=-1) - (offset - step).norm(dim=-1)
                features.append((closer / max(top, 1e-12)).unsqueeze(-1))
            elif part == "slot":
                features.append(slot_lookahead(obs.self_features.unsqueeze(-2), commands, dt=dt,
                                               position_scale=self.position_scale, fine_gain=self.fine_gain))
            else:
                features.append(neighbour_lookahead(
                    obs.neighbours.unsqueeze(2), obs.neighbour_mask.unsqueeze(2), commands, dt=dt,
                    position_scale=self.position_scale, velocity_scale=self.velocity_scale, reach=self.reach,
                ))
        return torch.cat(features, dim=-1)


class UtilityNetwork(nn.Module):
    """Q_i(o_i, ·): encoder → MLP head with one output per discrete action (+ the lookahead term).

    ``forward(obs: Observation (B, N, …)) -> utilities (B, N, U)``.
    """

    def __init__(
        self, encoder: nn.Module, embed_dim: int, hidden: Sequence[int], num_actions: int,
        lookahead: ActionLookahead | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.trunk = mlp(embed_dim, list(hidden[:-1]), hidden[-1], activate_output=True)
        self.out = nn.Linear(hidden[-1], num_actions)
        self.lookahead = lookahead
        self.feature_weights = nn.Linear(hidden[-1], lookahead.dims) if lookahead is not None and lookahead.dims else None
        self.num_actions = num_actions

    def forward(self, obs: Observation) -> torch.Tensor:
        h = self.trunk(self.encoder(obs))
        return self.out(h) + lookahead_term(self.lookahead, self.feature_weights, obs, h)


def lookahead_term(
    lookahead: ActionLookahead | None, weights: nn.Module | None, obs: Observation, h: torch.Tensor
) -> torch.Tensor | float:
    """c(h)·φ(o, a) (B, N, U), or 0 without a lookahead."""
    if lookahead is None or weights is None:
        return 0.0
    return (lookahead(obs) * weights(h).unsqueeze(-2)).sum(-1)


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
