"""Print the README's table of "ours" defaults: every spec field whose description says it is our decision.

The rows come from the pydantic models (field path, default, description), so
the README reads its numbers from the one place they are defined. Run it after
changing a default or its description and paste the output between the
``defaults-table`` markers in README.md (a test checks they match):

    python scripts/gen_defaults_table.py
"""

from __future__ import annotations

import json
import re
import types
import typing
from pathlib import Path
from typing import Any, Union

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FormationSpec
from ldectl.specs.scenario import ScenarioSpec

OURS = re.compile(r"\bours\b", re.IGNORECASE)
# Experiment fields documented under their own file kind instead.
SKIP = {
    ("experiment", "scenario"), ("experiment", "formation"),
    # mix members and held-out formations are scenarios and formations: their defaults are the rows above
    ("experiment", "formations.members[].formation"), ("experiment", "scenarios.members[].scenario"),
}
NO_DESCENT = {("experiment", "training.held_out_formations")}  # formations: their defaults are the rows above


def _members(annotation: Any) -> list[type[BaseModel]]:
    """The spec models an annotation holds: a model, a union of models, a list of them (Annotated unwrapped)."""
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    origin = typing.get_origin(annotation)
    if origin in (Union, types.UnionType, list):
        return [m for arg in typing.get_args(annotation) for m in _members(arg)]
    return []


def _kind_of(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("kind")
    if field is None:
        return None
    args = typing.get_args(field.annotation)
    return str(args[0]) if args else None


def _default(field: FieldInfo) -> Any:
    value = field.get_default(call_default_factory=True)
    return value.model_dump(mode="json") if isinstance(value, BaseModel) else value


def _show(value: Any) -> str:
    """A default as it would be written in YAML: text bare, the rest as JSON (null, true, [1, 2])."""
    if isinstance(value, str):
        return value
    return json.dumps(list(value) if isinstance(value, tuple) else value, separators=(", ", ": "))


Scope = tuple[tuple[str, ...], str]  # (the kinds of the innermost union above a field, the kind it sits in)
Rows = dict[tuple[str, str, str], dict[str, Any]]  # (spec, field path, default) -> default, meaning, the kinds it is in


def _walk(spec: str, models: list[type[BaseModel]], prefix: str, rows: Rows, scope: Scope | None) -> None:
    """Collect the "ours" fields of ``models`` (one model, or the members of one union) under ``prefix``."""
    kinds = tuple(str(_kind_of(m)) for m in models)
    for model in models:
        here = (kinds, str(_kind_of(model))) if len(models) > 1 else scope
        for name, field in model.model_fields.items():
            path = f"{prefix}{name}"
            if (spec, path) in SKIP:
                continue
            if field.description and OURS.search(field.description) and not field.is_required():
                fresh = {"default": _show(_default(field)), "meaning": field.description, "in": set()}
                row = rows.setdefault((spec, path, fresh["default"]), fresh)  # kinds that differ get rows of their own
                row["scope"] = here
                if here is not None:
                    row["in"].add(here[1])
            inner = _members(field.annotation) if (spec, path) not in NO_DESCENT else []
            if inner:
                list_of = typing.get_origin(field.annotation) is list
                _walk(spec, inner, f"{path}[]." if list_of else f"{path}.", rows, here)


def defaults_table() -> str:
    """The markdown table: spec kind, field path (with the kinds it applies to, when not all), default, meaning."""
    rows: Rows = {}
    _walk("scenario", _members(ScenarioSpec), "", rows, None)
    _walk("formation", _members(FormationSpec), "", rows, None)
    _walk("experiment", [ExperimentSpec], "", rows, None)
    lines = ["| spec | field | default | meaning |", "|---|---|---|---|"]
    for (spec, path, _), row in rows.items():
        field = f"`{path}`"
        if row["scope"] is not None and set(row["scope"][0]) != row["in"]:
            field += " (" + ", ".join(k for k in row["scope"][0] if k in row["in"]) + ")"
        meaning = row["meaning"].replace("|", "\\|")
        lines.append(f"| {spec} | {field} | `{row['default']}` | {meaning} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the table; with ``--write``, replace it in README.md between its markers."""
    import re
    import sys

    table = defaults_table()
    if "--write" not in sys.argv[1:]:
        print(table, end="")
        return
    readme = Path(__file__).resolve().parents[1] / "README.md"
    text = readme.read_text(encoding="utf-8")
    start, end = "<!-- defaults-table:start -->\n", "<!-- defaults-table:end -->"
    text = re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: start + table + end, text, flags=re.S)
    readme.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
