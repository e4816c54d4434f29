"""Critics of the on-policy learners: the centralised value (MAPPO, TarMAC), the local value (IPPO), COMA's
counterfactual Q, and the running normaliser their targets are learnt in.

All of them are shared by the drones and work for any N: the centralised
ones pool over the drones of one environment (a set critic, like the
MADDPG family's :class:`~ldectl.nn.critics.SetCritic`), so a run trained on 9
drones is judged, and evaluated, on 12 alike. Each has an encoder of its own
(OP keeps actor and critic networks apart).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ldectl.nn.comm import masked_attention
from ldectl.nn.critics import Lookahead
from ldectl.nn.mlp import mlp
from ldectl.sim.types import Observation

LOOKAHEAD_BRANCH = 32  # width of the counterfactual critic's per-action lookahead branch (ours)


class CentralValue(nn.Module):
    """V_i(s) for every drone from the whole swarm: ρ([φ(z_i), mean_j φ(z_j)]) (ours; OP concatenates a fixed N).

    ``forward(obs (B, N, …)) -> (B, N)``: permutation-equivariant over the drones.
    """

    def __init__(self, encoder: nn.Module, embed_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.encoder = encoder
        self.token = mlp(embed_dim, [], hidden[0], activate_output=True)
        self.head = mlp(2 * hidden[0], hidden[1:], 1)

    def forward(self, obs: Observation) -> torch.Tensor:
        tokens = self.token(self.encoder(obs))
        swarm = tokens.mean(dim=1, keepdim=True).expand_as(tokens)
        return self.head(torch.cat([tokens, swarm], dim=-1)).squeeze(-1)


class LocalValue(nn.Module):
    """V_i(o_i) from the drone's own observation alone (IPPO). ``forward(obs) -> (B, N)``."""

    def __init__(self, encoder: nn.Module, embed_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = mlp(embed_dim, hidden, 1)

    def forward(self, obs: Observation) -> torch.Tensor:
        return self.head(self.encoder(obs)).squeeze(-1)


class CounterfactualCritic(nn.Module):
    """COMA's Q_i(s, (u_−i, ·)) ∈ R^U for every drone i in one pass (Foerster et al., AAAI 2018).

    Each drone j becomes a token t_j = W z_j + E[u_j] (its embedding and its
    action); drone i attends over the *other* drones' tokens with a query from
    its own embedding, and ρ([ψ(z_i), c_i]) outputs one value per action of
    drone i. Its own action never enters its row, so the U outputs are Q for
    each u of drone i with the others' actions fixed, which is what the
    counterfactual baseline sums over. A lone drone (N = 1) attends to nobody
    and gets a zero context. PM's critic reads the fixed-size state and every
    other agent's one-hot action; attention over the others (ours) gives the
    same information for any N.

    With a ``lookahead`` (ours, the MADDPG family's critic lookahead), each
    action u of drone i also gets the features of where u takes the drone one
    step ahead (:class:`~ldectl.nn.critics.Lookahead` of its command
    ``table[u]``), read by a small branch whose output is added to ρ's: the
    value of "this command lands on the slot" or "closes in on a neighbour"
    then need not be learnt from the action index alone.

    ``forward(obs (B, N, …), actions (B, N) int64) -> (B, N, U)``.
    """

    def __init__(
        self,
        encoder: nn.Module,
        embed_dim: int,
        table: torch.Tensor,
        hidden: Sequence[int],
        *,
        key_dim: int = 32,
        lookahead: Lookahead | None = None,
        action_scale: float = 1.0,
    ) -> None:
        super().__init__()
        width, num_actions = hidden[0], int(table.shape[0])
        self.encoder = encoder
        self.own = mlp(embed_dim, [], width, activate_output=True)
        self.state = nn.Linear(embed_dim, width)
        self.action = nn.Embedding(num_actions, width)
        self.query = nn.Linear(embed_dim, key_dim)
        self.key = nn.Linear(width, key_dim)
        self.value = nn.Linear(width, width)
        self.head = mlp(2 * width, hidden[1:], num_actions)
        self.lookahead = lookahead if lookahead is not None and lookahead.parts else None
        self.register_buffer("table", table.clone())
        self.action_scale = action_scale
        if self.lookahead is not None:
            branch = LOOKAHEAD_BRANCH
            self.branch_context = nn.Linear(2 * width, branch)
            self.branch = mlp(branch + self.lookahead.dims + table.shape[1], [branch], 1)

    def forward(self, obs: Observation, actions: torch.Tensor) -> torch.Tensor:
        z = self.encoder(obs)
        tokens = torch.relu(self.state(z) + self.action(actions))
        n = z.shape[1]
        others = ~torch.eye(n, dtype=torch.bool, device=z.device).expand(z.shape[0], n, n)
        context = masked_attention(self.query(z), self.key(tokens), self.value(tokens), others)
        features = torch.cat([self.own(z), context], dim=-1)
        q = self.head(features)
        if self.lookahead is None:
            return q
        # every command of the table against every drone: an action axis after the drones
        ahead = self.lookahead(obs.map(lambda x: x.unsqueeze(2)), self.table)  # (B, N, U, L)
        b, _, u, _ = ahead.shape
        parts = [
            torch.relu(self.branch_context(features)).unsqueeze(2).expand(b, n, u, -1),
            ahead,
            (self.table / self.action_scale).expand(b, n, u, -1),
        ]
        return q + self.branch(torch.cat(parts, dim=-1)).squeeze(-1)


class ValueNorm(nn.Module):
    """Running mean and variance of value targets, debiased (OP's ValueNorm, itself PopArt without the rescale).

    After each ``update(x)``: m ← β·m + (1 − β)·mean(x), likewise for the
    mean of x², and a debiasing weight d ← β·d + (1 − β); the statistics are
    m/d and the variance m₂/d − (m/d)², floored at 1e-2. The critic learns
    ``normalize(target)`` and its output is read through ``denormalize``.
    Disabled (``enabled`` False), both maps are the identity and ``update``
    does nothing. The moments are float64 buffers, so they are in every
    checkpoint and restored exactly.
    """

    VAR_FLOOR = 1e-2
    DEBIAS_FLOOR = 1e-5

    def __init__(self, beta: float, enabled: bool = True) -> None:
        super().__init__()
        self.beta, self.enabled = beta, enabled
        self.register_buffer("running_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std) as float64 scalars."""
        d = self.debias.clamp_min(self.DEBIAS_FLOOR)
        mean = self.running_mean / d
        var = (self.running_mean_sq / d - mean.square()).clamp_min(self.VAR_FLOOR)
        return mean, var.sqrt()

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        if not self.enabled:
            return
        x = x.detach().to(torch.float64)
        b = self.beta
        self.running_mean.mul_(b).add_(x.mean() * (1.0 - b))
        self.running_mean_sq.mul_(b).add_(x.square().mean() * (1.0 - b))
        self.debias.mul_(b).add_(1.0 - b)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        mean, std = self.stats()
        return ((x.to(torch.float64) - mean) / std).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        mean, std = self.stats()
        return (x.to(torch.float64) * std + mean).to(x.dtype)
