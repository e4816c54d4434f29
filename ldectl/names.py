"""The rules for names users and the registry hand around: run labels, run ids, run keys.

One home for each pattern, read by the registry (``--name``, ``runs show``)
and by the experiment spec (its ``name`` is the run's label), so
``ldectl validate`` applies the rule ``ldectl train`` does. Every pattern
ends in ``\\Z``, not ``$``: ``$`` also matches before a trailing newline, and a
label ``"run\\n"`` is not a label.
"""

from __future__ import annotations

import re

RUN_ID_RE = re.compile(r"^\d{8}T\d{6}Z-[0-9a-f]{6}\Z")
LABEL_RE = re.compile(r"^[A-Za-z0-9._-]{1,128}\Z")
RUN_KEY_RE = re.compile(r"^[A-Za-z0-9._:=+-]{1,256}\Z")
LABEL_RULE = "use 1-128 characters from A-Z a-z 0-9 . _ -"


def label_problem(name: object) -> str | None:
    """Why ``name`` cannot be a run label, or None when it can."""
    if not isinstance(name, str) or not LABEL_RE.match(name):
        return "is not a valid run label"
    if RUN_ID_RE.match(name):
        return "looks like a run id"
    return None
