"""The shared actor and the policy (encoder + actor) that drones execute.

``ActionSpace`` holds the action-space maths: squashing the actor's raw
output into the space, and clipping noisy commands with the world's own law
(:mod:`ldectl.sim.speed_limit`). ``Policy``
is what an evaluation restores from a checkpoint: observation in, commanded
velocity in m/s out, for any N and any neighbour/obstacle padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from ldectl.nn.mlp import mlp
from ldectl.sim.speed_limit import limit_command
from ldectl.sim.types import Observation
from ldectl.specs.scenario import DroneSpec

_TINY = 1e-12


@dataclass(frozen=True)
class ActionSpace:
    """A drone's commanded-velocity space (docs/task.md#drones): a ball of radius v_max, or the box [v_min, v_max]^A."""

    kind: Literal["ball", "box"]
    dims: int
    v_max: float
    v_min: float = 0.0

    @classmethod
    def from_drone(cls, drone: DroneSpec) -> ActionSpace:
        return cls(kind=drone.action_space, dims=drone.action_dims, v_max=drone.v_max, v_min=drone.v_min)

    def squash(self, x: torch.Tensor) -> torch.Tensor:
        """Map unbounded actor outputs ``(..., A)`` into the space, in m/s.

        ``box`` is paper eq. 19: a = v_min + (tanh x + 1)/2 · (v_max − v_min)
        per axis. ``ball`` is a radial tanh (ours): a = v_max · tanh(‖x‖) ·
        x/‖x‖, which keeps the direction of x and puts the speed in
        [0, v_max). Per-axis tanh followed by a norm clip would also land in
        the ball, but the clip has no gradient along the radius for the half
        of the cube outside the ball, so the actor could not learn its speed there.
        """
        if self.kind == "box":
            return self.v_min + (torch.tanh(x) + 1.0) * (0.5 * (self.v_max - self.v_min))
        radius = torch.sqrt(x.square().sum(-1, keepdim=True) + _TINY)
        return x * (self.v_max * torch.tanh(radius) / radius)

    def with_noise(self, actions: torch.Tensor, noise_std: float, generator: torch.Generator | None) -> torch.Tensor:
        """``actions (…, A)`` plus Gaussian noise of std ``noise_std``·v_max, clipped to the space.

        The noise is drawn from ``generator`` on its device (the trainers keep
        theirs on the CPU) and moved to the actions'.
        """
        if noise_std > 0.0:
            if generator is None:
                raise ValueError("act: noise_std > 0 needs a torch.Generator")
            noise = torch.randn(actions.shape, generator=generator, device=generator.device)
            actions = actions + (noise_std * self.v_max) * noise.to(actions.device, actions.dtype)
        return self.clip(actions)

    def clip(self, actions: torch.Tensor) -> torch.Tensor:
        """Limit commands ``(..., A)`` with the world's law: norm clip (ball) or per-axis clamp (box)."""
        return limit_command(actions, self.kind, self.v_max, self.v_min)


class Actor(nn.Module):
    """μ(z_i): an MLP on the embedding with its output squashed into the action space (paper §III-E).

    One actor serves every drone. The last layer starts small (±3e-3, as in
    DDPG) so the first actions sit near hover, away from tanh saturation.

    ``forward(z (B, N, embed_dim)) -> actions (B, N, A)`` in m/s (with a leading G when stacked).
    """

    def __init__(self, embed_dim: int, hidden: Sequence[int], action_space: ActionSpace) -> None:
        super().__init__()
        self.net = mlp(embed_dim, hidden, action_space.dims)
        out_layer = self.net[-1]
        nn.init.uniform_(out_layer.weight, -3e-3, 3e-3)
        nn.init.uniform_(out_layer.bias, -3e-3, 3e-3)
        self.action_space = action_space

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.action_space.squash(self.net(z))


class Policy(nn.Module):
    """Encoder + actor: what each drone runs at execution time.

    ``forward(obs: Observation) -> actions (B, N, A)`` in m/s, inside the
    action space; ``embed(obs) -> z (B, N, embed_dim)``. A stacked policy
    (:mod:`ldectl.nn.stacked`) takes and gives every tensor with a leading G.
    """

    def __init__(self, encoder: nn.Module, actor: Actor) -> None:
        super().__init__()
        self.encoder = encoder
        self.actor = actor

    @property
    def action_space(self) -> ActionSpace:
        return self.actor.action_space

    def embed(self, obs: Observation) -> torch.Tensor:
        return self.encoder(obs)

    def forward(self, obs: Observation) -> torch.Tensor:
        return self.actor(self.encoder(obs))
