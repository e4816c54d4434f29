"""Print the defaults table of docs/on-policy.md from the on-policy spec models (a test checks the page matches).

One row per field of ``algorithm`` for MAPPO/IPPO, TarMAC and COMA: the
default of each (— where the learner has no such field) and the field's
description, which names the reference the value comes from or says *ours*.

    python scripts/gen_onpolicy_table.py          # print
    python scripts/gen_onpolicy_table.py --write  # replace it in docs/on-policy.md
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from ldectl.specs.onpolicy import ComaSpec, IppoSpec, MappoSpec, TarmacSpec

COLUMNS: tuple[tuple[str, type[BaseModel]], ...] = (("MAPPO, IPPO", MappoSpec), ("TarMAC", TarmacSpec), ("COMA", ComaSpec))
START, END = "<!-- onpolicy-defaults:start -->\n", "<!-- onpolicy-defaults:end -->"
PAGE = Path(__file__).resolve().parents[1] / "docs" / "on-policy.md"


def _show(value: Any) -> str:
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    if isinstance(value, str):
        return f"`{value}`"
    return "`" + json.dumps(value, separators=(", ", ": ")) + "`"


def defaults_table() -> str:
    """The markdown table, fields in the order the models declare them."""
    if set(MappoSpec.model_fields) != set(IppoSpec.model_fields):  # pragma: no cover - the column assumes it
        raise RuntimeError("MAPPO and IPPO no longer share their fields; give IPPO a column of its own")
    names: list[str] = []
    for _, model in COLUMNS:
        names += [name for name in model.model_fields if name != "kind" and name not in names]
    lines = ["| `algorithm.` field | " + " | ".join(label for label, _ in COLUMNS) + " | meaning and source |",
             "|---|" + "---|" * len(COLUMNS) + "---|"]
    for name in names:
        cells: list[str] = []
        meanings: dict[str, list[str]] = {}  # description -> the columns it describes
        for label, model in COLUMNS:
            field = model.model_fields.get(name)
            if field is None:
                cells.append("—")
                continue
            cells.append(_show(field.get_default(call_default_factory=True)))
            meanings.setdefault(field.description or "", []).append(label)
        if len(meanings) == 1:
            meaning = next(iter(meanings))
        else:  # the learners describe the field differently: say whose is whose
            meaning = " ".join(f"{' and '.join(labels)}: {text}" for text, labels in meanings.items())
        lines.append(f"| `{name}` | " + " | ".join(cells) + " | " + meaning.replace("|", "\\|") + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    table = defaults_table()
    if "--write" not in sys.argv[1:]:
        print(table, end="")
        return
    text = PAGE.read_text(encoding="utf-8")
    text = re.sub(re.escape(START) + ".*?" + re.escape(END), lambda _: START + table + END, text, flags=re.S)
    PAGE.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
