"""Reading spec files: YAML (safe loader only), kind detection, name lookup, error lines.

Every failure becomes a :class:`~ldectl.errors.SpecError` whose parts are the
file, the field path and what to do, so the CLI can print
``Error: <file>: <field>: <message>`` and exit 3.

Field paths are the user's: pydantic puts the tags of discriminated unions
(``fixed``, ``harmonic``) and the labels of plain unions (``str``,
``tagged-union[...]``) into an error's location; :func:`field_path` walks the
location alongside the parsed data and keeps only the keys and indices the user
wrote, so a negative radius reads ``obstacles.0.radius``.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import Any, Literal, get_args

import yaml
from pydantic import BaseModel, ValidationError

from ldectl.errors import SpecError
from ldectl.specs.base import FieldError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FORMATION_KINDS, FormationSpec, formation_adapter
from ldectl.specs.scenario import FixedScenarioSpec, RandomScenarioSpec, scenario_adapter

SpecKind = Literal["scenario", "formation", "experiment"]
SPEC_KINDS: tuple[SpecKind, ...] = ("scenario", "formation", "experiment")
LIBRARY = ("scenarios", "formations")
SCENARIO_KINDS = ("fixed", "random")
MAX_SPEC_BYTES = 4 * 1024 * 1024  # a spec file is a few hundred bytes; refuse what cannot be one

_SCENARIO_FIELDS = set(FixedScenarioSpec.model_fields) | set(RandomScenarioSpec.model_fields)


def library_dir(which: str) -> Path:
    """Folder of shipped ``scenarios`` or ``formations`` (inside the installed package)."""
    return Path(str(resources.files("ldectl") / "library" / which))


def shipped_names(which: str) -> list[str]:
    """Names of the shipped specs of one kind, sorted."""
    return sorted(p.stem for p in library_dir(which).glob("*.yaml"))


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with the safe loader; errors name the file, line and column."""
    try:
        if path.is_dir():
            raise SpecError(f"{path}", "is a folder", "give a YAML file")
        if path.stat().st_size > MAX_SPEC_BYTES:
            raise SpecError(f"{path}", "file too large", f"a spec file is at most {MAX_SPEC_BYTES // 1024 // 1024} MiB")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{path}", "file not found", "check the path") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}", f"byte {exc.start}", "not UTF-8 text; save the file as UTF-8") from None
    except OSError as exc:
        raise SpecError(f"{path}", "cannot read file", exc.strerror or str(exc)) from None
    return parse_yaml_text(text, str(path))


def parse_yaml_text(text: str, where: str) -> Any:
    """``yaml.safe_load`` with every failure turned into a SpecError that gives line and column."""
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        pos = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "YAML"
        problem = exc.problem or exc.context or str(exc).splitlines()[0]
        raise SpecError(where, pos, f"malformed YAML: {problem}") from None
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow; it carries an offset, not a mark
        raise SpecError(where, _line_column(text, exc.position), f"malformed YAML: {exc.reason} {_char(exc.character)}") from None
    except yaml.YAMLError as exc:
        raise SpecError(where, "YAML", f"malformed YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise SpecError(where, "YAML", "malformed YAML: nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as exc:
        # the safe constructors raise these for values the scanner accepts, e.g. the date 2024-13-45
        raise SpecError(where, _bad_value_position(text), f"malformed YAML value: {exc}") from None


class _MarkedSafeLoader(yaml.SafeLoader):
    """The safe loader, reporting where a value failed to construct (only used to locate an error)."""

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, TypeError, OverflowError) as exc:
            raise yaml.constructor.ConstructorError(None, None, str(exc), node.start_mark) from None


def _bad_value_position(text: str) -> str:
    try:
        yaml.load(text, Loader=_MarkedSafeLoader)  # a SafeLoader subclass: the safe constructors only
    except yaml.MarkedYAMLError as exc:
        if exc.problem_mark is not None:
            return f"line {exc.problem_mark.line + 1}, column {exc.problem_mark.column + 1}"
    except Exception:  # only locating: the original error is reported either way
        pass
    return "YAML"


def _line_column(text: str, offset: int) -> str:
    before = text[:offset]
    line = before.count("\n") + 1
    column = offset - (before.rfind("\n") + 1) + 1
    return f"line {line}, column {column}"


def _char(character: object) -> str:
    if isinstance(character, str) and len(character) == 1:
        character = ord(character)
    return f"U+{character:04X}" if isinstance(character, int) else repr(character)


def _fields_of(models: list[type[BaseModel]]) -> set[str]:
    return {name for model in models for name in model.model_fields}


def _formation_models() -> list[type[BaseModel]]:
    union, _ = get_args(FormationSpec)
    return list(get_args(union))


# Keys only one kind of file has, for telling files apart when `kind` does not.
_FORMATION_ONLY = _fields_of(_formation_models()) - _SCENARIO_FIELDS - set(ExperimentSpec.model_fields)
_EXPERIMENT_ONLY = set(ExperimentSpec.model_fields) - _SCENARIO_FIELDS - _fields_of(_formation_models())


def detect_kind(data: Any, where: str) -> SpecKind:
    """Tell a formation, scenario or experiment apart by its ``kind`` and its keys."""
    if data is None:
        raise SpecError(where, "(top level)", "the file is empty; a spec is a mapping of fields (see `ldectl spec schema`)")
    if not isinstance(data, dict):
        raise SpecError(where, "(top level)", f"expected a mapping of fields, got {_type_name(data)}")
    kind = data.get("kind")
    if isinstance(kind, str) and kind in FORMATION_KINDS:
        return "formation"
    if isinstance(kind, str) and kind in SCENARIO_KINDS:
        return "scenario"
    keys = {k for k in data if isinstance(k, str)}
    if keys & _EXPERIMENT_ONLY:
        return "experiment"
    if keys & _FORMATION_ONLY:
        return "formation"
    return "scenario"


def _type_name(value: object) -> str:
    names = {list: "a list", str: "text", int: "a number", float: "a number", bool: "true/false"}
    return names.get(type(value), type(value).__name__)


def validation_error(exc: ValidationError, where: str, data: Any = None) -> SpecError:
    """The first relevant pydantic error as a SpecError (field path + message); the count of the rest.

    Pass the validated ``data`` when you have it: the field path is then read
    against it exactly (see :func:`field_path`); without it, union tags are
    dropped by name.
    """
    errors = _relevant(exc.errors())
    first = errors[0]
    path = field_path(first["loc"], data, first["type"]) if data is not None else _path_by_name(first["loc"])
    msg = first["msg"]
    ctx = first.get("ctx") or {}
    error = ctx.get("error")
    if first["type"] == "string_type" and first["loc"][-1:] == ("str",):
        # `scenario: str | ScenarioSpec` given neither text nor a mapping
        msg, errors = "expected a shipped name, a path to a YAML file, or an inline spec", [first]
    elif isinstance(error, FieldError):
        path = [*path, *error.path]
        msg = error.message
    elif first["type"] == "extra_forbidden":
        msg = "unknown field; check the spelling (`ldectl spec schema` lists the fields)"
    elif first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        path = [*path, "kind"]
        expected = ctx.get("expected_tags") or ", ".join(repr(k) for k in _tags_for(first.get("input")))
        got = f"unknown kind {ctx['tag']!r}" if "tag" in ctx else "missing"
        msg = f"{got}; give one of {expected}" if expected else got
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if "input" in first and first["type"] not in ("extra_forbidden", "missing", "union_tag_invalid", "union_tag_not_found"):
        if not isinstance(first["input"], dict) and not isinstance(error, FieldError):
            msg += f" (got {_short_repr(first['input'])})"
    if len(errors) > 1:
        msg += f" ({len(errors) - 1} more error{'s' if len(errors) > 2 else ''})"
    return SpecError(where, ".".join(_show_part(p) for p in path) or "(top level)", msg)


def _relevant(errors: list[Any]) -> list[Any]:
    # `scenario: str | ScenarioSpec` fails on both branches for a mapping; "should be a
    # valid string" is noise when the user clearly wrote an inline spec.
    kept = [e for e in errors if not (e["type"] == "string_type" and isinstance(e.get("input"), (dict, list)))]
    return kept or errors


def _tags_for(value: object) -> tuple[str, ...]:
    if isinstance(value, dict) and any(k in value for k in _FORMATION_ONLY):
        return FORMATION_KINDS
    return ()


def field_path(loc: tuple[Any, ...], data: Any, error_type: str = "") -> list[str | int]:
    """The parts of a pydantic error location that the user wrote, read against the parsed ``data``.

    At each mapping, a union tag (the mapping's own ``kind``, or ``fixed`` for a
    scenario without one) and union labels come before the next key; they are
    skipped, except as the last part of an ``extra_forbidden`` error, where it is
    the unknown key itself. A part that is neither a key nor an index (a missing
    field, an invalid key) ends the path.
    """
    out: list[str | int] = []
    node: Any = data
    tag_skipped = False
    for i, part in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(node, dict):
            tag = str(node.get("kind", "fixed"))
            if not tag_skipped and part == tag and not (last and error_type == "extra_forbidden"):
                tag_skipped = True
                continue
            if part in node:
                out.append(part)
                node, tag_skipped = node[part], False
                continue
            if isinstance(part, str) and _is_union_label(part):
                continue
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            out.append(part)
            node, tag_skipped = node[part], False
            continue
        elif isinstance(part, str) and _is_union_label(part):
            continue
        out.append(part)
        node = None
    return out


def _is_union_label(part: str) -> bool:
    # pydantic names a plain union's members by their schema: "str", "tagged-union[...]", "function-after[...]"
    return part in ("str", "int", "float", "bool", "none") or "[" in part


_ALL_TAGS = set(FORMATION_KINDS) | set(SCENARIO_KINDS) | {
    "static", "linear", "harmonic", "circular", "random_walk", "lde-maddpg", "gat-maddpg", "maddpg", "qmix", "vdn", "roma",
}


def _path_by_name(loc: tuple[Any, ...]) -> list[str | int]:
    """Fallback without the data: drop union labels, and known tag names that stand before a key."""
    out: list[str | int] = []
    previous_was_tag = False
    for i, part in enumerate(loc):
        if isinstance(part, str) and _is_union_label(part):
            continue
        if isinstance(part, str) and part in _ALL_TAGS and not previous_was_tag and i < len(loc) - 1:
            previous_was_tag = True
            continue
        if isinstance(part, str) and part in _ALL_TAGS and i == len(loc) - 1 and not previous_was_tag:
            continue
        out.append(part)
        previous_was_tag = False
    return out


_PLAIN_KEY = re.compile(r"^[A-Za-z0-9_.+-]+$")


def _show_part(part: object) -> str:
    return str(part) if isinstance(part, int) or (isinstance(part, str) and _PLAIN_KEY.match(part)) else repr(part)


def _short_repr(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def build(data: Any, kind: SpecKind, where: str) -> BaseModel:
    """Validate parsed data as a spec of ``kind``."""
    try:
        if kind == "formation":
            return formation_adapter.validate_python(data)
        if kind == "scenario":
            return scenario_adapter.validate_python(data)
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where, data) from None
    except RecursionError:
        raise SpecError(where, "(top level)", "nested too deeply") from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise SpecError(where, "(top level)", str(exc)) from None


def load_file(path: Path, kind: SpecKind | None = None) -> tuple[SpecKind, BaseModel]:
    """Load any spec file; kind detected from content unless given."""
    data = read_yaml(path)
    kind = kind or detect_kind(data, str(path))
    if data is None:
        raise SpecError(str(path), "(top level)", f"the file is empty; a {kind} spec is a mapping of fields")
    return kind, build(data, kind, str(path))


def resolve_path(ref: str, which: str, base_dir: Path | None = None) -> Path:
    """A shipped name (``s7``, ``diamond-9``) or a path to a YAML file.

    A relative path is looked up in ``base_dir`` first (the folder of the
    experiment file that names it), then in the working directory.
    """
    candidate = Path(ref)
    if base_dir is not None and not candidate.is_absolute() and (base_dir / candidate).is_file():
        return base_dir / candidate
    if candidate.suffix in (".yaml", ".yml") or candidate.is_file():
        if not candidate.exists():
            raise SpecError(ref, "file not found", "check the path")
        return candidate
    shipped = library_dir(which) / f"{ref}.yaml"
    if "/" not in ref and shipped.exists():
        return shipped
    names = ", ".join(shipped_names(which))
    raise SpecError(f"{which[:-1]} '{ref}'", "not a shipped name or a file", f"use one of: {names}, or a path to a YAML file")


def load_scenario(ref: str | BaseModel, base_dir: Path | None = None) -> BaseModel:
    """A scenario spec from a name, path or an already-built model."""
    if isinstance(ref, BaseModel):
        return ref
    return load_file(resolve_path(ref, "scenarios", base_dir), "scenario")[1]


def load_formation(ref: str | BaseModel, base_dir: Path | None = None) -> BaseModel:
    """A formation spec from a name, path or an already-built model."""
    if isinstance(ref, BaseModel):
        return ref
    return load_file(resolve_path(ref, "formations", base_dir), "formation")[1]


def load_experiment(path: Path) -> ExperimentSpec:
    spec = load_file(path, "experiment")[1]
    if not isinstance(spec, ExperimentSpec):  # build() returns the model of the kind asked for
        raise SpecError(str(path), "(top level)", "not an experiment spec")
    return spec


def spec_label(ref: str | BaseModel) -> str:
    """A short label for a spec reference: its name, file stem, or ``inline``."""
    if isinstance(ref, BaseModel):
        return getattr(ref, "name", None) or "inline"
    return Path(ref).stem if ref.endswith((".yaml", ".yml")) else ref


class _SpecDumper(yaml.SafeDumper):
    """The safe dumper, writing vectors and other lists of plain values on one line: ``[30.0, 30.0, 60.0]``."""

    def represent_list(self, data: list[Any]) -> yaml.Node:
        flat = all(v is None or isinstance(v, (bool, int, float, str)) for v in data)
        return self.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_SpecDumper.add_representer(list, _SpecDumper.represent_list)


def dump_yaml(data: Any) -> str:
    """Plain data (a spec's ``model_dump(mode="json")``) as YAML, keys in field order."""
    return yaml.dump(data, Dumper=_SpecDumper, sort_keys=False, allow_unicode=True, width=120)


def to_yaml(model: BaseModel) -> str:
    """A spec as YAML text with every resolved value (round-trips through the loader)."""
    return dump_yaml(model.model_dump(mode="json"))
