"""Stacked networks: G independent copies of one network as parameters with a leading member dimension.

Training several seeds in one process (``ldectl train --seeds``) runs G
copies of every network side by side. Instead of G modules, one *stacked*
module holds each parameter as a ``(G, …)`` tensor and every layer runs as
one grouped matrix product over the leading dimension (``baddbmm``), so G
networks cost about as many kernel launches as one. A single run is a stack
of one.

Rules every module of :mod:`ldectl.nn` follows:

- A *plain* module (what :func:`stack_members` starts from, and what
  evaluation loads from a checkpoint) has today's parameter shapes and takes
  inputs without a member dimension.
- A *stacked* module has the same parameter names with a leading G, and
  takes inputs with a leading G: observations ``(G, B, N, …)``, embeddings
  ``(G, B, N, d)``. Layers tell the two apart by their weight's rank
  (:func:`is_stacked`), so one forward serves both.
- Member g of a stacked module is exactly the plain module whose parameters
  are the ``[g]`` slices: :func:`member_state` / :func:`load_member_state`
  convert, and :func:`member_view` builds a plain module whose parameters
  *are* those slices (views that follow every in-place update).

On one thread, member g of a stack computes bit for bit what the plain module
computes alone: a grouped product runs each member's matrix product with the
same kernel and summation order as ``addmm`` (checked in the tests).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import TypeVar

import torch
import torch.nn.functional as F
from torch import nn

M = TypeVar("M", bound=nn.Module)


class Dense(nn.Linear):
    """``nn.Linear`` (same parameters, same initialisation) that also runs stacked.

    Plain: ``x (…, in) → (…, out)``. Stacked (weight ``(G, out, in)``):
    ``x (G, …, in) → (G, …, out)``, one ``baddbmm`` for all members.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """x·Wᵀ + b for a plain ``weight (out, in)`` or a stacked one ``(G, out, in)`` (then ``x`` is ``(G, …, in)``).

    ``weight`` may be a column slice of a larger weight (a strided view): the
    product reads it in place.
    """
    if weight.dim() == 2:
        return F.linear(x, weight, bias)
    g, out_dim, in_dim = weight.shape
    if out_dim == 1 or in_dim == 1:
        # A product with a unit dimension takes another kernel for one batch than for several (a matrix-vector
        # product), so its results would depend on G; member by member it is each member's plain layer.
        parts = [F.linear(x[m], weight[m], bias[m] if bias is not None else None) for m in range(g)]
        return parts[0].unsqueeze(0) if g == 1 else torch.stack(parts)
    rows = x.reshape(g, -1, in_dim)
    if bias is None:
        y = torch.bmm(rows, weight.transpose(1, 2))
    else:
        y = torch.baddbmm(bias.unsqueeze(1), rows, weight.transpose(1, 2))
    return y.view(*x.shape[:-1], out_dim)


def split_linear(layer: nn.Linear, parts: Sequence[torch.Tensor]) -> torch.Tensor:
    """``layer`` applied to the concatenation of ``parts`` along the last axis, without concatenating.

    Each part meets its own block of columns and the products are summed (bias
    first); parts may differ in their broadcastable leading dimensions (a
    per-environment part ``(…, 1, F)`` beside per-drone parts ``(…, N, F)``), so
    a part shared by all drones is multiplied once per environment. The sum
    runs in another order than one product over the concatenation, so results
    agree with it to float rounding, not bit for bit.
    """
    weight, bias = layer.weight, layer.bias
    out: torch.Tensor | None = None
    start = 0
    for i, part in enumerate(parts):
        width = part.shape[-1]
        block = weight[..., start : start + width]
        term = linear(part, block, bias if i == 0 else None)
        out = term if out is None else out + term
        start += width
    if out is None or start != weight.shape[-1]:
        raise ValueError(f"parts cover {start} input columns of a layer with {weight.shape[-1]}")
    return out


def is_stacked(parameter: torch.Tensor, plain_dims: int) -> bool:
    """Whether ``parameter`` carries a member dimension (its plain form has ``plain_dims`` dimensions)."""
    return parameter.dim() == plain_dims + 1


def stack_members(modules: Sequence[M]) -> M:
    """One stacked module whose member g is ``modules[g]`` (all of one architecture); the inputs are not changed.

    Parameters become ``(G, …)`` leaves (requires_grad as the originals');
    the module has no buffers to stack (none of :mod:`ldectl.nn` has any).
    """
    if not modules:
        raise ValueError("stack_members needs at least one module")
    first = modules[0]
    if any(True for _ in first.buffers()):
        raise ValueError(f"{type(first).__name__} has buffers; stacking handles parameters only")
    stacked = copy.deepcopy(first)
    params = [dict(m.named_parameters()) for m in modules]
    if any(p.keys() != params[0].keys() for p in params):
        raise ValueError("stack_members: the modules do not share one architecture")
    for name, original in params[0].items():
        owner, leaf = _owner(stacked, name)
        data = torch.stack([p[name].detach() for p in params])
        owner._parameters[leaf] = nn.Parameter(data, requires_grad=original.requires_grad)
    return stacked


def _owner(module: nn.Module, name: str) -> tuple[nn.Module, str]:
    path, _, leaf = name.rpartition(".")
    return (module.get_submodule(path) if path else module), leaf


def member_state(stacked: nn.Module, g: int) -> dict[str, torch.Tensor]:
    """Member g's state dict (copies), with the plain module's keys and shapes."""
    return {name: p.detach()[g].clone() for name, p in stacked.named_parameters()}


@torch.no_grad()
def load_member_state(stacked: nn.Module, g: int, state: Mapping[str, torch.Tensor]) -> None:
    """Copy a plain state dict into member g; ValueError naming what does not fit."""
    params = dict(stacked.named_parameters())
    if set(state) != set(params):
        missing, unknown = sorted(set(params) - set(state)), sorted(set(state) - set(params))
        raise ValueError(f"state keys differ: missing {missing}, unknown {unknown}")
    for name, p in params.items():
        value = state[name]
        if tuple(value.shape) != tuple(p.shape[1:]):
            raise ValueError(f"{name} has shape {tuple(value.shape)}, expected {tuple(p.shape[1:])}")
        p[g].copy_(value)


def member_view(stacked: nn.Module, g: int, plain: M) -> M:
    """``plain`` (a fresh module of the same architecture) with its parameters replaced by views of member g.

    The view follows every in-place change of the stacked parameters (optimiser
    steps, soft updates, loaded states); its parameters need no gradient.
    """
    params = dict(stacked.named_parameters())
    for name, original in list(plain.named_parameters()):
        owner, leaf = _owner(plain, name)
        view = params[name].detach()[g]
        if view.shape != original.shape:
            raise ValueError(f"{name}: member shape {tuple(view.shape)} differs from the plain {tuple(original.shape)}")
        owner._parameters[leaf] = nn.Parameter(view, requires_grad=False)
    return plain
