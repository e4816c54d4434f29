"""What `formations` and `scenarios` list and show: JSON-ready summaries of specs.

Each function returns plain dicts and lists (the payload of the command's
``--json`` output, less ``schema_version``), so the CLI only renders them and
anything else can call them from Python. ``spec_schema`` gives the JSON Schema
of each spec kind, for editor completion.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel

from ldectl.errors import SpecError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FORMATION_KINDS, formation_adapter
from ldectl.specs.loading import (
    SPEC_KINDS,
    detect_kind,
    library_dir,
    load_formation,
    load_scenario,
    read_yaml,
    resolve_path,
    shipped_names,
)
from ldectl.specs.scenario import RandomObstaclesSpec, RandomScenarioSpec, scenario_adapter
from ldectl.specs.sweep import SweepSpec
from ldectl.specs.tune import TuneSpec

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
PAPER_SPEED_LIMIT = RandomObstaclesSpec.model_fields["speed_max"].default
"""The paper's stated top speed of dynamic obstacles, m/s (its own S7 exceeds it; shown, never enforced)."""


def load_named(ref: str, which: str) -> tuple[str, BaseModel]:
    """A shipped ``scenarios``/``formations`` spec by name, or one from a path; with its display name."""
    path = resolve_path(ref, which)
    expected = which[:-1]
    found = detect_kind(read_yaml(path), str(path))
    if found != expected:
        if found == "experiment":
            hint = "check it with `ldectl validate`"
        elif expected == "formation":
            hint = f"a formation needs `kind:` one of {', '.join(FORMATION_KINDS)}"
        else:
            hint = f"use `ldectl {found}s show`"
        article = "an" if found == "experiment" else "a"
        raise SpecError(str(path), "(top level)", f"this looks like {article} {found} file, not a {expected}: {hint}")
    spec = load_formation(str(path)) if which == "formations" else load_scenario(str(path))
    return getattr(spec, "name", None) or path.stem, spec


# --- formations ---------------------------------------------------------------


def formation_rows() -> list[dict[str, Any]]:
    """One row per shipped formation: name, kind, count, description."""
    rows = []
    for name in shipped_names("formations"):
        spec = load_formation(str(library_dir("formations") / f"{name}.yaml"))
        rows.append({"name": name, "kind": spec.kind, "count": spec.n_slots, "description": spec.description})
    return rows


def formation_summary(spec: BaseModel, name: str) -> dict[str, Any]:
    """Name, kind, slot count, spacing, slot offsets ``(N, 3)`` in metres, closest pair, full spec."""
    closest = spec.min_slot_distance()
    return {
        "name": name,
        "kind": spec.kind,
        "count": spec.n_slots,
        "spacing": spec.spacing,
        "slots": [[round(float(c), 6) for c in slot] for slot in spec.slot_offsets()],
        "min_slot_distance_m": _finite(round(closest, 6)),  # None for a single slot
        "spec": spec.model_dump(mode="json"),
    }


def _finite(value: float) -> float | None:
    """JSON has no inf or nan: such values are reported as null."""
    return value if math.isfinite(value) else None


# --- scenarios ----------------------------------------------------------------


def physics_label(spec: BaseModel) -> str:
    """The drone physics in a few words: ``first-order``, or ``a_max 5 m/s²`` and the other options in force."""
    drone, observation = spec.drone, spec.observation
    parts = ["first-order" if drone.dynamics == "first_order" else "second-order"]
    if drone.a_max is not None:
        parts = [f"a_max {drone.a_max:g} m/s²"]
    if drone.velocity_lag > 0:
        parts.append(f"lag {drone.velocity_lag:g} s")
    if drone.command_latency_steps:
        parts.append(f"command latency {drone.command_latency_steps}")
    if observation.latency_steps:
        parts.append(f"sensing latency {observation.latency_steps}")
    if observation.position_noise or observation.velocity_noise:
        parts.append(f"noise {observation.position_noise:g} m, {observation.velocity_noise:g} m/s")
    return ", ".join(parts)


def scenario_rows() -> list[dict[str, Any]]:
    """One row per shipped scenario: name, kind, obstacle count (a range for random), dynamic, physics,
    description."""
    rows = []
    for name in shipped_names("scenarios"):
        spec = load_scenario(str(library_dir("scenarios") / f"{name}.yaml"))
        rows.append(
            {
                "name": name,
                "kind": spec.kind,
                "obstacles": obstacle_count(spec),
                "dynamic": is_dynamic(spec),
                "physics": physics_label(spec),
                "description": spec.description,
            }
        )
    return rows


def obstacle_count(spec: BaseModel) -> int | str:
    """The number of obstacles, or ``"min-max"`` for a random scenario."""
    if isinstance(spec, RandomScenarioSpec):
        gen = spec.generator
        return str(gen.count_min) if gen.count_min == gen.count_max else f"{gen.count_min}-{gen.count_max}"
    return len(spec.obstacles)


def is_dynamic(spec: BaseModel) -> bool:
    """Whether any obstacle moves (for a random scenario: whether the generator may draw a moving one)."""
    if isinstance(spec, RandomScenarioSpec):
        gen = spec.generator
        return gen.count_max > 0 and any(kind != "static" for kind in gen.motion_kinds)
    return any(ob.motion.kind != "static" for ob in spec.obstacles)


def obstacle_rows(spec: BaseModel) -> list[dict[str, Any]]:
    """Each fixed obstacle's position, radius, motion kind and peak speed (m/s); empty for random scenarios."""
    if isinstance(spec, RandomScenarioSpec):
        return []
    return [
        {
            "position": list(ob.position),
            "radius": ob.radius,
            "motion": ob.motion.kind,
            "peak_speed_m_s": _finite(round(ob.peak_speed(), 6)),
        }
        for ob in spec.obstacles
    ]


def scenario_summary(spec: BaseModel, name: str) -> dict[str, Any]:
    """Name, kind, the full resolved spec, obstacle rows; a random scenario adds its generator parameters."""
    summary: dict[str, Any] = {
        "name": name,
        "kind": spec.kind,
        "spec": spec.model_dump(mode="json"),
        "obstacles": obstacle_rows(spec),
    }
    if isinstance(spec, RandomScenarioSpec):
        summary["generator"] = spec.generator.model_dump(mode="json")
    return summary


# --- schemas ------------------------------------------------------------------


def spec_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of a ``scenario``, ``formation``, ``experiment``, ``sweep`` or ``tune`` file."""
    if kind == "scenario":
        schema = scenario_adapter.json_schema()
    elif kind == "formation":
        schema = formation_adapter.json_schema()
    elif kind == "experiment":
        schema = ExperimentSpec.model_json_schema()
    elif kind == "sweep":
        schema = SweepSpec.model_json_schema()
    elif kind == "tune":
        schema = TuneSpec.model_json_schema()
    else:
        raise SpecError(f"spec kind '{kind}'", "unknown", f"use one of: {', '.join(SPEC_KINDS)}")
    return {"$schema": JSON_SCHEMA_DIALECT, "title": f"ldectl {kind} spec", **{k: v for k, v in schema.items() if k != "title"}}

