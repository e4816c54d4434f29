"""Torch state as named tensors and back, without pickle: what a checkpoint (:mod:`ldectl.store.checkpoint`) holds.

A nested ``state_dict`` (a learner's, an optimiser's) splits into named
tensors and a JSON skeleton; the skeleton and tensors join back into the same
state. Random generators' states become tensors too.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import torch

from ldectl.errors import CheckpointError

NAME_PART = re.compile(r"^[A-Za-z0-9_.:+-]+\Z")  # one part of a tensor key, between '/'
FIX_DAMAGED = (
    "restore the file from a backup, or use an older checkpoint with --checkpoint step_N (listed by `ldectl runs show RUN_ID`)"
)


def split_state(state: Mapping[str, Any], prefix: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split a nested state (a learner's or an optimiser's ``state_dict``) into named tensors and a JSON skeleton.

    Tensors are named ``<prefix>/<path>`` by their keys in the nesting
    (``policy/encoder.layers.0.weight``, ``algo/optimizers/actor/state/0/exp_avg``)
    and copied to the CPU. The skeleton keeps every plain value (learning
    rates, betas, counters) and marks each tensor's place with
    ``{"$tensor": name}``; int-keyed dicts become ``{"$items": [[k, v], ...]}``
    and tuples ``{"$tuple": [...]}``, so :func:`join_state` restores the exact
    structure. This is the one way a checkpoint stores structured state.
    """
    tensors: dict[str, torch.Tensor] = {}

    def encode(value: Any, path: list[str]) -> Any:
        if isinstance(value, torch.Tensor):
            parts = path if all(NAME_PART.match(p) and p not in (".", "..") for p in path) else []
            key = "/".join([prefix, *parts]) if parts else ""
            if not key or key in tensors:
                key = f"{prefix}/_t{len(tensors)}"
            tensors[key] = value.detach().cpu().clone()
            return {"$tensor": key}
        if isinstance(value, Mapping):
            if all(isinstance(k, str) and not k.startswith("$") for k in value):
                return {k: encode(v, [*path, k]) for k, v in value.items()}
            return {"$items": [[encode(k, path), encode(v, [*path, str(k)])] for k, v in value.items()]}
        if isinstance(value, tuple):
            return {"$tuple": [encode(v, [*path, str(i)]) for i, v in enumerate(value)]}
        if isinstance(value, list):
            return [encode(v, [*path, str(i)]) for i, v in enumerate(value)]
        if value is None or isinstance(value, str | int | float | bool):
            return value
        raise TypeError(f"state at {'/'.join(path)!r} holds a {type(value).__name__}")

    skeleton = encode(dict(state), [])
    return tensors, skeleton


def join_state(tensors: Mapping[str, torch.Tensor], skeleton: Mapping[str, Any]) -> dict[str, Any]:
    """Rebuild the nested state :func:`split_state` split (tensors are cloned)."""

    def decode(value: Any) -> Any:
        if isinstance(value, dict):
            if set(value) == {"$tensor"}:
                key = value["$tensor"]
                if not isinstance(key, str) or key not in tensors:
                    raise CheckpointError(f"stored state refers to missing tensor {key!r}", "", FIX_DAMAGED)
                return tensors[key].clone()
            if set(value) == {"$items"}:
                return {decode(k): decode(v) for k, v in value["$items"]}
            if set(value) == {"$tuple"}:
                return tuple(decode(v) for v in value["$tuple"])
            return {k: decode(v) for k, v in value.items()}
        if isinstance(value, list):
            return [decode(v) for v in value]
        return value

    if not isinstance(skeleton, Mapping):
        raise CheckpointError("stored state skeleton is not a mapping", "", FIX_DAMAGED)
    return decode(dict(skeleton))


def rng_state_tensors(
    generators: Mapping[str, torch.Generator] | None = None,
    *,
    prefix: str = "rng",
    include_cuda: bool = False,
) -> dict[str, torch.Tensor]:
    """The torch RNG states as uint8 tensors: the global CPU generator, each named
    generator, and (with ``include_cuda``) every CUDA device's default generator."""
    states = {f"{prefix}/torch_cpu": torch.get_rng_state()}
    for name, generator in (generators or {}).items():
        states[f"{prefix}/generators/{name}"] = generator.get_state()
    if include_cuda and torch.cuda.is_available():
        for index, state in enumerate(torch.cuda.get_rng_state_all()):
            states[f"{prefix}/cuda/{index}"] = state
    return states


def restore_rng_state(
    tensors: Mapping[str, torch.Tensor],
    generators: Mapping[str, torch.Generator] | None = None,
    *,
    prefix: str = "rng",
) -> None:
    """Put back what :func:`rng_state_tensors` captured (CUDA states only if present)."""

    def state(key: str) -> torch.Tensor:
        if key not in tensors:
            raise CheckpointError(f"checkpoint has no RNG state {key!r}", "", FIX_DAMAGED)
        return tensors[key].detach().to("cpu", torch.uint8)

    torch.set_rng_state(state(f"{prefix}/torch_cpu"))
    for name, generator in (generators or {}).items():
        generator.set_state(state(f"{prefix}/generators/{name}"))
    cuda_keys = sorted((k for k in tensors if k.startswith(f"{prefix}/cuda/")), key=lambda k: int(k.rsplit("/", 1)[1]))
    if cuda_keys and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([state(k) for k in cuda_keys])
