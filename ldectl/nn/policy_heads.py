"""Stochastic policies of the on-policy learners: a squashed Gaussian over the speed ball, a categorical over
the discrete velocity set, and the body (encoder, optional messages, MLP) both stand on.

Gaussian. The actor outputs the mean μ of a diagonal Gaussian over an
unbounded pre-squash vector u; the log-std is a learnt state-independent
parameter (OP's DiagGaussian). A sample u is squashed into the action space
by :meth:`ActionSpace.squash` (the radial tanh into the ball by default), and
the rollout stores u, never the squashed or clipped command: the squash is a
bijection, so π_new(a)/π_old(a) = N(u; μ_new, σ_new)/N(u; μ_old, σ_old) (the
Jacobians cancel) and the PPO ratio is exact from u alone. Storing the
squashed command and inverting it would need atanh of values at the ball's
edge, which is where the numbers break (tianshou#312). The entropy bonus is
the Gaussian's, before the squash. Evaluation flies the mode, squash(μ).

Categorical. Logits over the U commands of a
:class:`~ldectl.nn.discrete.VelocityTable`; the table's rows are a buffer of
the policy, so a checkpoint flies exactly the set it was trained on.
Evaluation flies the most likely command (greedy argmax).

Every policy maps ``Observation (B, N, …) → commands (B, N, A)`` in m/s for
any N, like the MADDPG family's :class:`~ldectl.nn.actor.Policy`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from ldectl.nn.actor import ActionSpace
from ldectl.nn.comm import TargetedComm, hearing_mask
from ldectl.nn.mlp import mlp
from ldectl.sim.types import Observation

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
OUTPUT_GAIN = 0.01  # orthogonal gain of the last actor layer: a first policy near its mean (OP)


class ActorBody(nn.Module):
    """Encoder → (optional) targeted messages → MLP: each drone's features for its action head.

    ``forward(obs) -> h (B, N, hidden[-1])``. With ``comm`` the drones of each
    environment exchange messages between the encoder and the MLP (TarMAC);
    ``position_scale``, ``comm_radius`` and ``self_messages`` say who hears whom
    (:func:`~ldectl.nn.comm.hearing_mask`).
    """

    def __init__(
        self,
        encoder: nn.Module,
        embed_dim: int,
        hidden: Sequence[int],
        *,
        comm: TargetedComm | None = None,
        position_scale: float = 1.0,
        comm_radius: float | None = None,
        self_messages: bool = True,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.comm = comm
        self.position_scale, self.comm_radius, self.self_messages = position_scale, comm_radius, self_messages
        self.trunk = mlp(embed_dim, hidden[:-1], hidden[-1], activate_output=True)
        self.out_dim = hidden[-1]

    def forward(self, obs: Observation) -> torch.Tensor:
        z = self.encoder(obs)
        if self.comm is not None:
            hears = hearing_mask(obs, position_scale=self.position_scale, radius=self.comm_radius,
                                 self_messages=self.self_messages)
            z = self.comm(z, hears)
        return self.trunk(z)


def _small_output(layer: nn.Linear) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain=OUTPUT_GAIN)
    nn.init.zeros_(layer.bias)
    return layer


class GaussianPolicy(nn.Module):
    """A diagonal Gaussian over pre-squash actions, squashed into ``action_space``.

    ``distribution(obs) -> (mean (B, N, A), log_std (A,))``; ``forward(obs)`` the
    mode squash(mean) in m/s (what an evaluation flies).
    """

    def __init__(self, body: ActorBody, action_space: ActionSpace, log_std_init: float) -> None:
        super().__init__()
        self.body = body
        self.mean = _small_output(nn.Linear(body.out_dim, action_space.dims))
        self.log_std = nn.Parameter(torch.full((action_space.dims,), float(log_std_init)))
        self._action_space = action_space

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    def distribution(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        return self.mean(self.body(obs)), self.log_std

    def forward(self, obs: Observation) -> torch.Tensor:
        return self._action_space.squash(self.mean(self.body(obs)))


def gaussian_log_prob(sample: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(u; μ, σ²) summed over the last axis: ``sample``, ``mean`` (…, A), ``log_std`` (A,) → (…)."""
    z = (sample - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - _LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the diagonal Gaussian (before the squash), a scalar: Σ_a (log σ_a + ½ log 2πe)."""
    return (log_std + _LOG_SQRT_2PI + 0.5).sum()


def sample_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """A pre-squash sample u = μ + σ·ε (ε drawn on the generator's device, then moved) and its log-probability."""
    noise = torch.randn(mean.shape, generator=generator, device=generator.device).to(mean.device, mean.dtype)
    sample = mean + torch.exp(log_std) * noise
    return sample, gaussian_log_prob(sample, mean, log_std)


class CategoricalPolicy(nn.Module):
    """Logits over a discrete velocity set; ``table`` (U, A) holds each action's command in m/s.

    ``logits(obs) -> (B, N, U)``; ``forward(obs)`` the greedy command table[argmax] (B, N, A).
    """

    def __init__(self, body: ActorBody, table: torch.Tensor, action_space: ActionSpace) -> None:
        super().__init__()
        self.body = body
        self.head = _small_output(nn.Linear(body.out_dim, table.shape[0]))
        self.register_buffer("table", table.clone())
        self._action_space = action_space

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    @property
    def size(self) -> int:
        return int(self.table.shape[0])

    def logits(self, obs: Observation) -> torch.Tensor:
        return self.head(self.body(obs))

    def commands(self, index: torch.Tensor) -> torch.Tensor:
        """Commands (…, A) in m/s of action indices (…)."""
        return self.table[index]

    def forward(self, obs: Observation) -> torch.Tensor:
        return self.commands(self.logits(obs).argmax(-1))
