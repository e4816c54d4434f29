"""What the on-policy learners (MAPPO, IPPO, TarMAC, COMA) share: building their encoders and actor bodies,
the minibatch split, one clipped gradient step, and their checkpoint state.

A learner here keeps its networks in :attr:`OnPolicyBase.networks` and its
optimisers in :attr:`OnPolicyBase.optimizers`; :meth:`OnPolicyBase.state_dict`
is both, plus the gradient-step count, as one nested mapping.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping
from typing import Any

import torch
from torch import nn

from ldectl.nn.actor import ActionSpace
from ldectl.nn.comm import TargetedComm
from ldectl.nn.encoders import GATEncoder, MLPEncoder
from ldectl.nn.policy_heads import ActorBody
from ldectl.specs.onpolicy import TarmacSpec, _OnPolicySpec
from ldectl.specs.scenario import ObservationSpec


def build_encoder(spec: _OnPolicySpec, observation: ObservationSpec, kind: str | None = None) -> nn.Module:
    """The encoder ``kind`` names (default ``spec.encoder``): LDE-MADDPG's GAT, or MADDPG's flat MLP over the
    padded observation."""
    if (kind or spec.encoder) == "gat":
        return GATEncoder(
            spec.embed_dim, layers=spec.gat_layers, heads=spec.gat_heads, own_velocity=spec.own_velocity,
            fine_gain=spec.slot_fine_gain,
        )
    return MLPEncoder(
        spec.embed_dim, observation.max_neighbours, observation.max_obstacles, own_velocity=spec.own_velocity,
        fine_gain=spec.slot_fine_gain,
    )


def build_actor_body(spec: _OnPolicySpec, observation: ObservationSpec) -> ActorBody:
    """Encoder → messages (TarMAC only) → MLP ``actor_hidden``: the part of every actor before its head."""
    comm = None
    extra: dict[str, Any] = {}
    if isinstance(spec, TarmacSpec):
        comm = TargetedComm(spec.embed_dim, spec.comm_rounds, spec.comm_key_dim, spec.comm_value_dim)
        extra = {"position_scale": observation.position_scale, "comm_radius": spec.comm_radius,
                 "self_messages": spec.self_messages}
    return ActorBody(build_encoder(spec, observation), spec.embed_dim, spec.actor_hidden, comm=comm, **extra)


def minibatches(count: int, parts: int, generator: torch.Generator, device: torch.device) -> Iterator[torch.Tensor]:
    """A random split of ``range(count)`` into ``parts`` near-equal index tensors (the order from ``generator``)."""
    order = torch.randperm(count, generator=generator).to(device)
    yield from torch.tensor_split(order, min(parts, count))


def gradient_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, max_grad_norm: float | None) -> float:
    """Backpropagate ``loss`` into this optimiser's parameters only, clip their norm, step; the unclipped norm."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    limit = max_grad_norm if max_grad_norm is not None else float("inf")
    norm = torch.nn.utils.clip_grad_norm_([p for p in params if p.grad is not None], limit)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return float(norm)


class OnPolicyBase:
    """Named networks and optimisers, the gradient-step count, and their state (subclasses set them up)."""

    kind: str
    policy: nn.Module
    networks: dict[str, nn.Module]
    optimizers: dict[str, torch.optim.Optimizer]
    updates: int

    @property
    def action_space(self) -> ActionSpace:
        return self.policy.action_space  # type: ignore[no-any-return]

    def counters(self) -> dict[str, int]:
        """Plain counters a resume restores (subclasses add theirs)."""
        return {"updates": self.updates}

    def load_counters(self, counters: Mapping[str, Any]) -> None:
        self.updates = int(counters.get("updates", 0))

    def state_dict(self) -> dict[str, Any]:
        """``modules`` (each network's state dict, normaliser moments included), ``optimizers`` (Adam moments
        and steps) and ``counters``, all copies."""
        return {
            "modules": {name: {k: v.detach().clone() for k, v in m.state_dict().items()} for name, m in self.networks.items()},
            "optimizers": {name: copy.deepcopy(opt.state_dict()) for name, opt in self.optimizers.items()},
            "counters": self.counters(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned; ValueError if it belongs to another kind or shape of learner."""
        modules, optimizers = state.get("modules", {}), state.get("optimizers", {})
        if set(modules) != set(self.networks) or set(optimizers) != set(self.optimizers):
            raise ValueError(
                f"state holds networks {sorted(modules)} and optimisers {sorted(optimizers)}; "
                f"a {self.kind} learner has {sorted(self.networks)} and {sorted(self.optimizers)}"
            )
        for name, module in self.networks.items():
            try:
                module.load_state_dict(modules[name], strict=True)
            except RuntimeError as exc:
                raise ValueError(f"state of {name} does not fit this {self.kind} learner: {exc}") from exc
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(optimizers[name])
        self.load_counters(state.get("counters", {}))

