"""Print (or, with ``--write``, replace) the defaults table of docs/value-based.md from the spec models.

Every field of the QMIX, VDN and ROMA specs with its default, the learners
that have it, and its description (which says where the value comes from):
the page reads its numbers from the one place they are defined, and a test
checks the two agree.

    python scripts/gen_value_defaults.py --write
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from ldectl.specs.valuebased import QmixSpec, RomaSpec, VdnSpec

PAGE = Path(__file__).resolve().parent.parent / "docs" / "value-based.md"
MARKERS = re.compile(r"(<!-- value-defaults:start -->\n)(.*?)(<!-- value-defaults:end -->)", re.S)
MODELS = (QmixSpec, VdnSpec, RomaSpec)


def _show(value: Any) -> str:
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    return value if isinstance(value, str) else json.dumps(value, separators=(", ", ": "))


def value_defaults_table() -> str:
    """One row per field (``kind`` aside), in the order of the QMIX, VDN, then ROMA models."""
    rows: dict[str, dict[str, Any]] = {}
    for model in MODELS:
        kind = model.model_fields["kind"].default
        for name, field in model.model_fields.items():
            if name == "kind":
                continue
            row = rows.setdefault(name, {"default": _show(field.get_default(call_default_factory=True)),
                                         "meaning": field.description or "", "in": []})
            row["in"].append(kind)
    lines = ["| field | learners | default | meaning |", "|---|---|---|---|"]
    for name, row in rows.items():
        meaning = row["meaning"].replace("|", "\\|")
        lines.append(f"| `{name}` | {', '.join(row['in'])} | `{row['default']}` | {meaning} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    table = value_defaults_table()
    if "--write" in sys.argv[1:]:
        text = PAGE.read_text(encoding="utf-8")
        PAGE.write_text(MARKERS.sub(lambda m: m.group(1) + table + m.group(3), text), encoding="utf-8")
    else:
        sys.stdout.write(table)


if __name__ == "__main__":
    main()
