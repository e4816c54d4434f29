"""Reading spec files: YAML (safe loader only), kind detection, name lookup, error lines.

Every failure becomes a :class:`~ldectl.errors.SpecError` whose parts are the
file, the field path and what to do, so the CLI can print
``Error: <file>: <field>: <message>`` and exit 3.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ValidationError

from ldectl.errors import SpecError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FORMATION_KINDS, formation_adapter
from ldectl.specs.scenario import scenario_adapter

SpecKind = Literal["scenario", "formation", "experiment"]
LIBRARY = ("scenarios", "formations")


def library_dir(which: str) -> Path:
    """Folder of shipped ``scenarios`` or ``formations`` (inside the installed package)."""
    return Path(str(resources.files("ldectl") / "library" / which))


def shipped_names(which: str) -> list[str]:
    """Names of the shipped specs of one kind, sorted."""
    return sorted(p.stem for p in library_dir(which).glob("*.yaml"))


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with the safe loader; errors name the file, line and column."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{path}", "file not found", "check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}", "cannot read file", str(exc)) from None
    return parse_yaml_text(text, str(path))


def parse_yaml_text(text: str, where: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        pos = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "YAML"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError(where, pos, f"malformed YAML: {problem}") from None


def detect_kind(data: Any, where: str) -> SpecKind:
    """Tell a formation, scenario or experiment apart by its keys."""
    if not isinstance(data, dict):
        raise SpecError(where, "(top level)", f"expected a mapping of fields, got {type(data).__name__}")
    if data.get("kind") in FORMATION_KINDS:
        return "formation"
    if {"algorithm", "budget", "training", "formation"} & data.keys():
        return "experiment"
    return "scenario"


def validation_error(exc: ValidationError, where: str) -> SpecError:
    """The first pydantic error as a SpecError (field path + message); the count of the rest."""
    errors = exc.errors()
    first = errors[0]
    loc = ".".join(str(p) for p in first["loc"] if not _is_union_tag(p)) or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown field; check the spelling (`ldectl spec schema` lists the fields)"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if "input" in first and first["type"] not in ("extra_forbidden", "missing") and not isinstance(first["input"], dict):
        msg += f" (got {first['input']!r})"
    if len(errors) > 1:
        msg += f" ({len(errors) - 1} more error{'s' if len(errors) > 2 else ''})"
    return SpecError(where, loc, msg)


def _is_union_tag(part: object) -> bool:
    # pydantic puts the discriminator's tag (e.g. "harmonic") or a class name into loc
    return isinstance(part, str) and (part in FORMATION_KINDS or part in ("fixed", "random") or part.endswith("Spec") or part in (
        "static", "linear", "harmonic", "circular", "random_walk", "lde-maddpg", "gat-maddpg", "maddpg",
    ) or part.startswith(("function-", "tagged-union")))


def build(data: Any, kind: SpecKind, where: str) -> BaseModel:
    """Validate parsed data as a spec of ``kind``."""
    try:
        if kind == "formation":
            return formation_adapter.validate_python(data)
        if kind == "scenario":
            return scenario_adapter.validate_python(data)
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where) from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise SpecError(where, "(top level)", str(exc)) from None


def load_file(path: Path, kind: SpecKind | None = None) -> tuple[SpecKind, BaseModel]:
    """Load any spec file; kind detected from content unless given."""
    data = read_yaml(path)
    kind = kind or detect_kind(data, str(path))
    return kind, build(data, kind, str(path))


def resolve_path(ref: str, which: str) -> Path:
    """A shipped name (``s7``, ``diamond-9``) or a path to a YAML file."""
    candidate = Path(ref)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        if not candidate.exists():
            raise SpecError(ref, "file not found", "check the path")
        return candidate
    shipped = library_dir(which) / f"{ref}.yaml"
    if shipped.exists():
        return shipped
    names = ", ".join(shipped_names(which))
    raise SpecError(f"{which[:-1]} '{ref}'", "not a shipped name or a file", f"use one of: {names}, or a path to a YAML file")


def load_scenario(ref: str | BaseModel) -> BaseModel:
    """A scenario spec from a name, path or an already-built model."""
    if isinstance(ref, BaseModel):
        return ref
    return load_file(resolve_path(ref, "scenarios"), "scenario")[1]


def load_formation(ref: str | BaseModel) -> BaseModel:
    """A formation spec from a name, path or an already-built model."""
    if isinstance(ref, BaseModel):
        return ref
    return load_file(resolve_path(ref, "formations"), "formation")[1]


def load_experiment(path: Path) -> ExperimentSpec:
    spec = load_file(path, "experiment")[1]
    assert isinstance(spec, ExperimentSpec)
    return spec


def spec_label(ref: str | BaseModel) -> str:
    """A short label for a spec reference: its name, file stem, or ``inline``."""
    if isinstance(ref, BaseModel):
        return getattr(ref, "name", None) or "inline"
    return Path(ref).stem if ref.endswith((".yaml", ".yml")) else ref


def to_yaml(model: BaseModel) -> str:
    """A spec as YAML text with every resolved value (round-trips through the loader)."""
    return yaml.safe_dump(model.model_dump(mode="json"), sort_keys=False)
