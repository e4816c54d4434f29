"""ROMA's networks (Wang et al. 2020, TonghanWang/ROMA): stochastic roles that generate each drone's utility head.

``RoleUtility``: the encoder embeds o_i into z_i; a role net gives the role
distribution N(μ(z_i), σ²(z_i)) with σ² = max(exp(·), var_floor) per
dimension; a role ρ_i passes a small net and then two linear maps that
*generate* the last layer of the drone's utility head, W(ρ_i) (H × U) and
b(ρ_i) (U), so Q_i(o_i, ·) = h_iᵀ W(ρ_i) + b(ρ_i) with h_i a ReLU layer over
z_i, plus the per-action lookahead term of
:class:`~ldectl.nn.utilities.UtilityNetwork` when one is given (ours). Its
deterministic forward flies the role means (what evaluation uses);
:meth:`RoleUtility.sample` draws ρ_i = μ + σ·ε for a given standard normal ε.

``RolePosterior``: the variational estimator q_ξ(ρ_i | trajectory) of the
identifiability loss. ROMA conditions it on the GRU's previous hidden state
(detached) and the current input; this project's policies are feed-forward,
so it reads the (detached) embedding z_i and the drone's previous action
(one-hot, with an extra slot for "none" at an episode's first step).

``Dissimilarity``: ROMA's learnt d_φ(ρ_i, ρ_j) over pairs of roles.

Departures from ROMA's code: no BatchNorm in these nets (in the reference it
normalises over whichever drones share a forward pass, so one drone's role
would depend on the others and on the batch size), and the role net reads
the encoder's embedding rather than the raw input. Widths default to ROMA's
NN_HIDDEN_SIZE (16) with its LeakyReLU.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ldectl.nn.mlp import mlp
from ldectl.nn.utilities import ActionLookahead, lookahead_term
from ldectl.sim.types import Observation


def _two_layer(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.LeakyReLU(), nn.Linear(hidden, out_dim))


def gaussian_params(raw: torch.Tensor, var_floor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``raw (…, 2d)`` → mean (…, d) and variance max(exp(raw₂), var_floor) (…, d), as ROMA's code."""
    mean, log_var = raw.chunk(2, dim=-1)
    return mean, log_var.exp().clamp_min(var_floor)


@dataclass
class RoleSample:
    """One forward pass with sampled roles: utilities (B, N, U), role mean and variance (B, N, d),
    the sampled roles (B, N, d) and the embeddings (B, N, E)."""

    utilities: torch.Tensor
    mean: torch.Tensor
    var: torch.Tensor
    roles: torch.Tensor
    embedding: torch.Tensor


class RoleUtility(nn.Module):
    """Role-conditioned utilities Q_i(o_i, ·; ρ_i) (see the module docstring).

    ``forward(obs (B, N, …)) -> (B, N, U)`` with ρ_i = μ(o_i);
    ``sample(obs, noise (B, N, d)) -> RoleSample`` with ρ_i = μ + σ·noise.
    """

    def __init__(
        self, encoder: nn.Module, embed_dim: int, hidden: Sequence[int], num_actions: int, *, latent_dim: int,
        role_hidden: int, var_floor: float, lookahead: ActionLookahead | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        width = hidden[-1]
        self.trunk = mlp(embed_dim, list(hidden[:-1]), width, activate_output=True)
        self.role_net = _two_layer(embed_dim, role_hidden, 2 * latent_dim)
        self.latent_net = nn.Sequential(nn.Linear(latent_dim, role_hidden), nn.LeakyReLU())
        self.weight_head = nn.Linear(role_hidden, width * num_actions)
        self.bias_head = nn.Linear(role_hidden, num_actions)
        self.num_actions, self.width = num_actions, width
        self.latent_dim, self.var_floor = latent_dim, var_floor
        self.lookahead = lookahead
        self.feature_weights = nn.Linear(width, lookahead.dims) if lookahead is not None and lookahead.dims else None

    def role_distribution(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance (B, N, d) of the roles of embeddings z (B, N, E)."""
        return gaussian_params(self.role_net(z), self.var_floor)

    def utilities_of(self, obs: Observation, z: torch.Tensor, roles: torch.Tensor) -> torch.Tensor:
        """Utilities (B, N, U) of observations with embeddings z (B, N, E) under roles (B, N, d)."""
        h = self.trunk(z)  # (B, N, H)
        code = self.latent_net(roles)
        weight = self.weight_head(code).unflatten(-1, (self.width, self.num_actions))  # (B, N, H, U)
        q = (h.unsqueeze(-2) @ weight).squeeze(-2) + self.bias_head(code)
        return q + lookahead_term(self.lookahead, self.feature_weights, obs, h)

    def sample(self, obs: Observation, noise: torch.Tensor) -> RoleSample:
        z = self.encoder(obs)
        mean, var = self.role_distribution(z)
        roles = mean + var.sqrt() * noise
        return RoleSample(self.utilities_of(obs, z, roles), mean, var, roles, z)

    def forward(self, obs: Observation) -> torch.Tensor:
        z = self.encoder(obs)
        mean, _ = self.role_distribution(z)
        return self.utilities_of(obs, z, mean)


class RolePosterior(nn.Module):
    """q_ξ(ρ_i | z_i, previous action): ``forward(z (…, E), previous (…) int64 in [0, U]) -> mean, var (…, d)``.

    Index U stands for "no previous action" (the first step of an episode).
    """

    def __init__(self, embed_dim: int, num_actions: int, *, latent_dim: int, role_hidden: int, var_floor: float) -> None:
        super().__init__()
        self.net = _two_layer(embed_dim + num_actions + 1, role_hidden, 2 * latent_dim)
        self.num_actions, self.var_floor = num_actions, var_floor

    def forward(self, z: torch.Tensor, previous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        one_hot = F.one_hot(previous, self.num_actions + 1).to(z.dtype)
        return gaussian_params(self.net(torch.cat([z, one_hot], dim=-1)), self.var_floor)


class Dissimilarity(nn.Module):
    """d_φ(ρ_i, ρ_j) ≥ 0: ``forward(a (…, d), b (…, d)) -> (…)``."""

    def __init__(self, latent_dim: int, role_hidden: int) -> None:
        super().__init__()
        self.net = _two_layer(2 * latent_dim, role_hidden, 1)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([a, b], dim=-1)).squeeze(-1).abs()
