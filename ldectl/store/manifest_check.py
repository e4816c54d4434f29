"""What a readable manifest is: the type of every field the registry reads, checked before anything uses it.

A manifest edited by hand, cut short or crafted (deep nesting, integers of a
thousand digits, a list where ``checkpoints`` should be a mapping) must not
reach code that indexes into it: :func:`check_manifest` refuses it with a
:class:`~ldectl.errors.CheckpointError` naming the field, so ``runs list``
skips that one run (and reports it) while the others list, and ``eval`` or
``runs show`` of it exit 4 naming the file. Unknown keys are kept: newer
versions may add fields.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from typing import Any

from ldectl.errors import CheckpointError, clip_repr

_INT64 = (-(2**63), 2**63)
CHECKPOINT_POINTER_RE = re.compile(r"^checkpoints/step_\d{1,19}\.h5\Z")
EVAL_PATH_RE = re.compile(r"^evals/[^/\x00]{1,255}\Z")
_FIX = "restore the file, or remove the run with `ldectl runs rm RUN_ID`"


def _is_int(value: object, low: int = _INT64[0]) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value < _INT64[1]


def _is_number(value: object) -> bool:
    return (isinstance(value, float) and math.isfinite(value)) or _is_int(value)


def _optional(test: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda value: value is None or test(value)


def _is_str(value: object) -> bool:
    return isinstance(value, str)


def _is_pointers(value: object) -> bool:
    if not isinstance(value, Mapping):
        return False
    return all(value.get(key) is None or (isinstance(value.get(key), str) and CHECKPOINT_POINTER_RE.match(value[key]))
               for key in ("last", "best"))


def _is_evals(value: object) -> bool:
    return isinstance(value, list) and all(
        isinstance(e, Mapping) and isinstance(e.get("eval_id"), str) and isinstance(e.get("path"), str)
        and EVAL_PATH_RE.match(e["path"]) is not None
        for e in value
    )


# field → (test, what it must be); a field that is absent is not checked (older manifests lack some)
_FIELDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "run_id": (_is_str, "text"),
    "name": (_optional(_is_str), "text or null"),
    "algo": (_is_str, "text"),
    "scenario": (_is_str, "text"),
    "formation": (_is_str, "text"),
    "seed": (_is_int, "a 64-bit integer"),
    "run_key": (_optional(_is_str), "text or null"),
    "status": (_is_str, "text"),
    "created_at": (_is_str, "text"),
    "updated_at": (_is_str, "text"),
    "step": (lambda v: _is_int(v, 0), "a non-negative 64-bit integer"),
    "frames": (lambda v: _is_int(v, 0), "a non-negative 64-bit integer"),
    "episodes": (lambda v: _is_int(v, 0), "a non-negative 64-bit integer"),
    "updates": (lambda v: _is_int(v, 0), "a non-negative 64-bit integer"),
    "best_step": (_optional(lambda v: _is_int(v, 0)), "a non-negative 64-bit integer or null"),
    "checkpoints": (_is_pointers, "a mapping whose last and best are null or checkpoints/step_<n>.h5"),
    "best_score": (_optional(_is_number), "a finite number or null"),
    "final_metrics": (_optional(lambda v: isinstance(v, Mapping)), "a mapping or null"),
    "best_metrics": (_optional(lambda v: isinstance(v, Mapping)), "a mapping or null"),
    "evals": (_is_evals, "a list of entries with eval_id and path evals/<file>"),
    "budget": (_optional(lambda v: isinstance(v, Mapping)), "a mapping or null"),
    "spec_hash": (_is_str, "text"),
}
_REQUIRED = ("run_id", "status", "checkpoints", "evals")


def check_manifest(manifest: Mapping[str, Any], where: str, statuses: tuple[str, ...]) -> None:
    """Refuse a manifest whose known fields have the wrong type or whose ``status`` is not one of ``statuses``."""
    for key in _REQUIRED:
        if key not in manifest:
            raise CheckpointError(f"manifest has no {key!r}", where, _FIX)
    for key, (test, must_be) in _FIELDS.items():
        if key in manifest and not test(manifest[key]):
            raise CheckpointError(f"manifest field {key!r} is {clip_repr(manifest[key])}, not {must_be}", where, _FIX)
    if manifest["status"] not in statuses:
        raise CheckpointError(
            f"manifest status {clip_repr(manifest['status'])} is not one of {', '.join(statuses)}", where, _FIX
        )
