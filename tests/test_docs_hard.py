"""docs/controllers.md and docs/hard-scenarios.md read their numbers from the spec models."""

from __future__ import annotations

import json
import re
from pathlib import Path

from pydantic import BaseModel

from ldectl.specs.controllers import ControllersSpec
from ldectl.specs.loading import shipped_names
from ldectl.specs.scenario import DroneSpec, ObservationSpec

DOCS = Path(__file__).resolve().parents[1] / "docs"


def leaf_defaults(model: type[BaseModel], prefix: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for name, field in model.model_fields.items():
        default = field.get_default(call_default_factory=True)
        if isinstance(default, BaseModel):
            out |= leaf_defaults(type(default), f"{prefix}{name}.")
        else:
            out[f"{prefix}{name}"] = default
    return out


def table_rows(text: str) -> dict[str, str]:
    """``| `field` | `default` | …`` rows: field → default as written."""
    return dict(re.findall(r"^\| `([^`]+)` \| `([^`]*)` \|", text, re.M))


def shown(value: object) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def test_every_controller_parameter_is_documented_with_its_default() -> None:
    rows = table_rows((DOCS / "controllers.md").read_text(encoding="utf-8"))
    expected = leaf_defaults(ControllersSpec, "controllers.")
    assert {path: rows.get(path) for path in expected} == {path: shown(v) for path, v in expected.items()}


def test_physics_options_are_documented_with_their_defaults() -> None:
    rows = table_rows((DOCS / "hard-scenarios.md").read_text(encoding="utf-8"))
    fields = {f"drone.{n}": DroneSpec.model_fields[n].default
              for n in ("dynamics", "a_max", "velocity_lag", "command_latency_steps")}
    fields |= {f"observation.{n}": ObservationSpec.model_fields[n].default
               for n in ("position_noise", "velocity_noise", "latency_steps")}
    assert {path: rows.get(path) for path in fields} == {path: shown(v) for path, v in fields.items()}


def test_every_hard_scenario_is_described() -> None:
    text = (DOCS / "hard-scenarios.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `([a-z-]+)` \| (?!`)", text, re.M))
    shipped = {name for name in shipped_names("scenarios") if not re.fullmatch(r"s\d|random", name)}
    assert {name for name in shipped if not name.endswith("-a5")} == listed
    assert all(f"{name}-a5" in shipped for name in listed)
