"""One Adam for G stacked networks (:mod:`ldectl.nn.stacked`), as if each member had its own.

Adam is elementwise, so one optimiser over ``(G, …)`` parameters steps every
member exactly as a separate optimiser over its slice would (same moments,
same step count: members always update together). What is *not*
elementwise is gradient clipping, which :func:`clip_members` does per member,
and the state a checkpoint stores, which :func:`member_optimizer_state` and
:func:`load_member_optimizer_state` convert to and from the single-network
format (``torch.optim.Adam.state_dict`` of one member's parameters).

The fused Adam kernel is used wherever torch has one (CPU and CUDA float
parameters): one call steps every parameter, where the default
implementation launches about ten operations per parameter tensor.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch

_MOMENTS = ("exp_avg", "exp_avg_sq")


def stacked_adam(params: Sequence[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam (torch's defaults besides ``lr``) over stacked parameters, fused where torch supports it."""
    params = list(params)
    fused = all(p.dtype.is_floating_point and p.device.type in ("cpu", "cuda") for p in params)
    return torch.optim.Adam(params, lr=lr, fused=fused or None)


def parameters_of(optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
    return [p for group in optimizer.param_groups for p in group["params"]]


def clip_members(grads: Sequence[torch.Tensor | None], members: int, max_norm: float | None) -> torch.Tensor:
    """Each member's gradient norm ``(G,)`` over all ``grads`` (each ``(G, …)``), before clipping.

    With ``max_norm``, member g's gradients are scaled by min(1, max_norm / (norm_g + 1e-6)), the rule of
    ``torch.nn.utils.clip_grad_norm_`` applied to each member alone.
    """
    present = [g for g in grads if g is not None]
    if not present:
        return torch.zeros(members)
    flat = torch.cat([g.reshape(members, -1) for g in present], dim=1)
    norm = torch.linalg.vector_norm(flat, dim=1)
    if max_norm is not None:
        scale = (max_norm / (norm + 1e-6)).clamp_(max=1.0)
        for g in present:
            g.mul_(scale.view(members, *([1] * (g.dim() - 1))))
    return norm


def member_optimizer_state(optimizer: torch.optim.Optimizer, g: int) -> dict[str, Any]:
    """Member g's state in the format of ``state_dict()`` of an Adam over its own parameters (copies)."""
    full = optimizer.state_dict()
    state: dict[int, dict[str, Any]] = {}
    for index, entry in full["state"].items():
        state[index] = {
            key: value[g].clone() if key in _MOMENTS else (value.clone() if torch.is_tensor(value) else value)
            for key, value in entry.items()
        }
    return {"state": state, "param_groups": copy.deepcopy(full["param_groups"])}


@torch.no_grad()
def load_member_optimizer_state(optimizer: torch.optim.Optimizer, g: int, saved: Mapping[str, Any]) -> None:
    """Put a single-network Adam state into member g; every member must be at the same step.

    The saved learning rate and flags are not read: they are the spec's, which
    built this optimiser. Raises ValueError when the state does not fit.
    """
    params = parameters_of(optimizer)
    entries = saved.get("state", {})
    for index, p in enumerate(params):
        entry = entries.get(index, entries.get(str(index)))
        if entry is None:
            if entries:
                raise ValueError(f"optimiser state has no entry for parameter {index}")
            continue  # a state from before the first step: nothing to load
        state = optimizer.state[p]
        if not state:
            fused = bool(optimizer.param_groups[0].get("fused"))
            state["step"] = (torch.zeros((), dtype=torch.float32, device=p.device) if fused
                             else torch.tensor(0.0, dtype=torch.float32))
            for key in _MOMENTS:
                state[key] = torch.zeros_like(p, memory_format=torch.preserve_format)
        for key in _MOMENTS:
            value = torch.as_tensor(entry[key])
            if tuple(value.shape) != tuple(p.shape[1:]):
                raise ValueError(f"optimiser {key} of parameter {index} has shape {tuple(value.shape)}, "
                                 f"expected {tuple(p.shape[1:])}")
            state[key][g].copy_(value)
        step = float(entry["step"])
        current = float(state["step"])
        if current not in (0.0, step) and g > 0:
            raise ValueError(f"members are at different optimiser steps ({current:g} and {step:g})")
        state["step"].fill_(step)
