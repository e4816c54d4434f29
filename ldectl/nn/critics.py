"""Critics of the MADDPG family: global Q_g (set or concat) and local Q_l (paper §III-D).

Each critic takes embeddings from a critic encoder and actions in m/s; it
divides actions by ``action_scale`` (v_max) itself, so its inputs are O(1).
A critic built with ``extra_dims`` > 0 also reads per-drone features
``extra (B, N, extra_dims)`` that depend on the action (the learner's
lookahead, see :func:`slot_lookahead` and :func:`neighbour_lookahead`),
joined to each drone's action.

Each critic's first layer is applied block by block (:func:`~ldectl.nn.stacked.split_linear`):
the embedding block, the action block and, for the local critic, the mean
embedding z̄ once per environment. The actor's update then back-propagates
through the action block alone, and the weights and their shapes are those of
one layer on the concatenation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from ldectl.nn.encoders import fine_copy
from ldectl.nn.mlp import mlp
from ldectl.nn.stacked import split_linear
from ldectl.sim.types import SLOT_OFFSET, Observation

SLOT_LOOKAHEAD_DIM = 4  # fine copy of the next slot offset (3) and its log-distance (1)
NEIGHBOUR_LOOKAHEAD_DIM = 4  # summed proximity-weighted directions to the neighbours next step (3), the largest proximity (1)
LOOKAHEAD_DIMS = {"slot": SLOT_LOOKAHEAD_DIM, "neighbours": NEIGHBOUR_LOOKAHEAD_DIM}
NEIGHBOUR_REACH = 2.0  # the neighbour lookahead sees neighbours within this many d_safe (ours)


def slot_lookahead(
    self_features: torch.Tensor, actions: torch.Tensor, *, dt: float, position_scale: float, fine_gain: float
) -> torch.Tensor:
    """Each drone's slot offset one step ahead under its command, coded for a critic: (B, N, 4).

    Under first-order dynamics (docs/task.md#drones) the next offset is exactly
    y = x − dt·a, with x the slot offset; in units of ``position_scale`` the
    features are the fine copy g·y / max(1, ‖g·y‖) (as the encoder codes x)
    and log(1 + ‖y‖). A critic that reads them can rank "this command lands
    on the slot" without first learning to subtract the action from the
    offset (ours). Actions with fewer than 3 axes (the planar variant) keep
    their altitude: the missing axes count as 0.
    """
    offset = self_features[..., SLOT_OFFSET]
    ahead = offset - _spatial(actions, offset.shape[-1]) * (dt / position_scale)
    return torch.cat([fine_copy(ahead, fine_gain), torch.log1p(ahead.norm(dim=-1, keepdim=True))], dim=-1)


def neighbour_lookahead(
    neighbours: torch.Tensor,
    neighbour_mask: torch.Tensor,
    actions: torch.Tensor,
    *,
    dt: float,
    position_scale: float,
    velocity_scale: float,
    reach: float,
) -> torch.Tensor:
    """Where each sensed neighbour will be one step ahead, relative to the drone under its command: (B, N, 4).

    A neighbour j at r = p_j − p_i flying v_j (its last command, the one
    first-order dynamics keep if it does not change) will be at
    r′ = r + dt·(v_j − a_i). Each neighbour gets a proximity
    w = max(0, 1 − ‖r′‖/``reach``) (1 at contact, 0 from ``reach`` metres);
    the features are Σ_j w_j·r′_j/‖r′_j‖ and max_j w_j, zero with no
    neighbour within reach (ours). Permutation- and padding-invariant, and
    they tell a critic which commands close in on a neighbour.
    """
    relative = neighbours[..., 0:3] * position_scale
    velocity = neighbours[..., 3:6] * velocity_scale
    step = _spatial(actions, 3).unsqueeze(-2)
    ahead = relative + dt * (velocity - step)  # (B, N, K, 3) metres
    distance = ahead.norm(dim=-1, keepdim=True)
    proximity = (1.0 - distance / reach).clamp_min(0.0) * neighbour_mask.unsqueeze(-1)
    direction = ahead / distance.clamp_min(1e-6)
    pulled = (proximity * direction).sum(-2)
    closest = proximity.amax(-2) if proximity.shape[-2] > 0 else proximity.sum(-2)
    return torch.cat([pulled, closest], dim=-1)


@dataclass(frozen=True)
class Lookahead:
    """The lookahead parts a learner's critics read (``critic_lookahead``) and the scales they need.

    ``dt`` is the scenario's time step, ``position_scale`` and ``velocity_scale`` the observation's,
    ``fine_gain`` the encoder's slot fine gain, ``reach`` the neighbour reach in metres.
    ``lookahead(obs, actions)`` gives the parts joined in ``parts`` order, (B, N, dims), or None without parts.
    """

    parts: tuple[str, ...]
    dt: float
    position_scale: float
    velocity_scale: float
    fine_gain: float
    reach: float

    @property
    def dims(self) -> int:
        return sum(LOOKAHEAD_DIMS[part] for part in self.parts)

    def __call__(self, obs: Observation, actions: torch.Tensor) -> torch.Tensor | None:
        if not self.parts:
            return None
        features = {
            "slot": lambda: slot_lookahead(
                obs.self_features, actions, dt=self.dt, position_scale=self.position_scale, fine_gain=self.fine_gain
            ),
            "neighbours": lambda: neighbour_lookahead(
                obs.neighbours, obs.neighbour_mask, actions, dt=self.dt, position_scale=self.position_scale,
                velocity_scale=self.velocity_scale, reach=self.reach,
            ),
        }
        return torch.cat([features[part]() for part in self.parts], dim=-1)


def _spatial(actions: torch.Tensor, dims: int) -> torch.Tensor:
    """Actions padded with zeros to ``dims`` spatial axes (the planar variant commands no climb)."""
    if actions.shape[-1] < dims:
        return torch.nn.functional.pad(actions, (0, dims - actions.shape[-1]))
    return actions


def _joined(actions: torch.Tensor, action_scale: float, extra: torch.Tensor | None) -> torch.Tensor:
    scaled = actions / action_scale
    return scaled if extra is None else torch.cat([scaled, extra], dim=-1)


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``x`` (…, N, d) over its drones, the real ones alone when ``mask`` (…, N) bool is given
    (a padded world's transitions, docs/swarm-sizes.md): ``(…, d)``."""
    if mask is None:
        return x.mean(dim=-2)
    weight = mask.unsqueeze(-1).to(x.dtype)
    return (x * weight).sum(dim=-2) / weight.sum(dim=-2).clamp_min(1.0)


def _rest(net: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """``net`` after its first layer, applied to that layer's output ``h``."""
    for layer in list(net)[1:]:
        h = layer(h)
    return h


class SetCritic(nn.Module):
    """Permutation-invariant global critic for any N (ours, the default, docs/learners.md#lde-maddpg).

    Q_g = ρ(mean_i φ([z_i, a_i / v_max])), φ the first hidden layer shared by
    all drones, ρ the remaining hidden layers and a scalar output.

    ``forward(z (B, N, embed_dim), actions (B, N, A), extra=None, mask=None) -> (B,)``; ``mask`` (B, N) bool
    pools the real drones of a padded world alone.
    """

    def __init__(
        self, embed_dim: int, action_dims: int, hidden: Sequence[int], action_scale: float, extra_dims: int = 0
    ) -> None:
        super().__init__()
        self.per_drone = mlp(embed_dim + action_dims + extra_dims, [], hidden[0], activate_output=True)
        self.head = mlp(hidden[0], hidden[1:], 1)
        self.action_scale = action_scale

    def forward(
        self, z: torch.Tensor, actions: torch.Tensor, extra: torch.Tensor | None = None, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        first = split_linear(self.per_drone[0], [z, _joined(actions, self.action_scale, extra)])
        per_drone = _rest(self.per_drone, first)
        pooled = per_drone.mean(dim=-2) if mask is None else masked_mean(per_drone, mask)
        return self.head(pooled).squeeze(-1)


class ConcatCritic(nn.Module):
    """The paper's global critic (eq. 11–12): an MLP on all embeddings and actions, fixed N.

    ``forward(z (B, N, embed_dim), actions (B, N, A), extra=None) -> (B,)``; N must equal ``num_agents``.
    """

    def __init__(
        self,
        embed_dim: int,
        action_dims: int,
        hidden: Sequence[int],
        action_scale: float,
        num_agents: int,
        extra_dims: int = 0,
    ) -> None:
        super().__init__()
        self.net = mlp(num_agents * (embed_dim + action_dims + extra_dims), hidden, 1)
        self.num_agents = num_agents
        self.action_scale = action_scale

    def forward(
        self, z: torch.Tensor, actions: torch.Tensor, extra: torch.Tensor | None = None, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        if mask is not None and not bool(mask.all()):
            raise ValueError("the concat critic cannot pool a padded swarm; use global_critic: set for mixed sizes")
        n = z.shape[-2]
        if n != self.num_agents:
            raise ValueError(
                f"the concat critic was built for {self.num_agents} drones and got {n}; "
                "use global_critic: set for other swarm sizes"
            )
        joined = _joined(actions, self.action_scale, extra)
        first = split_linear(self.net[0], [z.flatten(-2), joined.flatten(-2)])
        return _rest(self.net, first).squeeze(-1)


class LocalCritic(nn.Module):
    """Q_l(z_i, a_i, z̄), z̄ the swarm's mean embedding (paper eq. 14–17); shared by all drones.

    ``forward(z (B, N, embed_dim), actions (B, N, A), extra=None, mask=None) -> (B, N)``; with ``mask`` (B, N)
    bool, z̄ is the mean over the real drones of a padded world.
    """

    def __init__(
        self, embed_dim: int, action_dims: int, hidden: Sequence[int], action_scale: float, extra_dims: int = 0
    ) -> None:
        super().__init__()
        self.net = mlp(2 * embed_dim + action_dims + extra_dims, hidden, 1)
        self.action_scale = action_scale

    def forward(
        self, z: torch.Tensor, actions: torch.Tensor, extra: torch.Tensor | None = None, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        # z̄ (…, 1, d): its product is taken once per environment
        context = z.mean(dim=-2, keepdim=True) if mask is None else masked_mean(z, mask).unsqueeze(-2)
        first = split_linear(self.net[0], [z, _joined(actions, self.action_scale, extra), context])
        return _rest(self.net, first).squeeze(-1)
