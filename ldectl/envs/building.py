"""What every adapter and the evaluation runner resolve first: specs with overrides, and the device.

Every adapter (``SwarmEnv``, ``SwarmVectorEnv``, ``SwarmParallelEnv``) takes the
same arguments: a scenario and a formation (shipped names, YAML paths or built
models) and keyword overrides of scenario fields. Overrides are validated by the
scenario model itself, so a misspelled key is an error, never a silent default.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from pydantic import BaseModel, ValidationError

from ldectl.errors import UsageError
from ldectl.specs import check_pair, load_formation, load_scenario, scenario_adapter
from ldectl.specs.loading import validation_error


def apply_overrides(scenario: BaseModel, overrides: Mapping[str, Any]) -> BaseModel:
    """A copy of ``scenario`` with ``overrides`` merged in and validated.

    Keys are scenario fields; nested fields are reached with a dict
    (``episode={"t_max": 20}``) or a dotted key (``{"episode.t_max": 20}``).
    Nested dicts are merged into the existing values, not replaced.

    Raises:
        SpecError: an unknown field or an invalid value.
    """
    if not overrides:
        return scenario
    data = scenario.model_dump(mode="python")
    for key, value in overrides.items():
        path = key.split(".")
        target = data
        for part in path[:-1]:
            node = target.get(part)
            if not isinstance(node, dict):
                node = {}
                target[part] = node
            target = node
        leaf = path[-1]
        if isinstance(value, Mapping) and isinstance(target.get(leaf), dict):
            target[leaf] = _deep_merge(target[leaf], value)
        else:
            target[leaf] = value
    try:
        return scenario_adapter.validate_python(data)
    except ValidationError as exc:
        raise validation_error(exc, "scenario overrides") from None


def _deep_merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def resolve_specs(
    scenario: str | BaseModel, formation: str | BaseModel, overrides: Mapping[str, Any] | None = None
) -> tuple[BaseModel, BaseModel]:
    """The scenario (with overrides) and formation models, checked as a pair."""
    scenario_spec = apply_overrides(load_scenario(scenario), overrides or {})
    formation_spec = load_formation(formation)
    check_pair(scenario_spec, formation_spec)
    return scenario_spec, formation_spec


def resolve_device(device: str | torch.device) -> torch.device:
    """``auto`` picks CUDA when it is available; anything else is passed to torch."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"device '{device}'", "CUDA is not available on this machine", "use --device cpu or auto")
    try:
        return torch.device(device)
    except RuntimeError:
        raise UsageError(f"device '{device}'", "not a torch device", "use auto, cpu or cuda") from None
