"""``metrics.h5``: a run's training log as HDF5 columns, rebuilt from ``metrics.jsonl``.

``metrics.jsonl`` stays the source of truth (append-only, one JSON object
per line); ``metrics.h5`` holds the same records, those a reader keeps
(:func:`ldectl.store.metrics_log.effective_records`), for readers that want
arrays. Layout (``format_version`` 1.x)::

    /                   attrs: format="ldectl.metrics", format_version, ldectl_version,
                               run_id, records, source="metrics.jsonl", source_bytes
    /<kind>/            one group per record kind (train, update, eval, resume, ...);
                        attrs: count, index="frames"
    /<kind>/frames      the index: the frame count of each record
    /<kind>/<field>     one dataset of length count per field; attrs: field (its name
                        in the log), type (what the JSON values are: int, float, bool, str, json)
    /<kind>/_order      each record's position among all records, to merge the kinds back in log order

Values: ``float`` columns are float64 with NaN where a record has null or
lacks the field; ``int`` and ``bool`` columns are int64 and bool when every
record has a value, else float64 with NaN; ``str`` columns are UTF-8
strings; anything else (lists, objects, mixed types, strings with gaps) is
``json``: UTF-8 JSON text per record (``null`` where missing).

The file is replaced atomically (written to a temp file beside it, fsynced,
renamed over it), so a reader, or a kill during the rewrite, finds the
previous file whole. The trainer rebuilds it at every checkpoint and when a
run ends; ``ldectl runs reindex`` rebuilds the stale ones.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import ldectl
from ldectl.errors import CheckpointError
from ldectl.store.durable import fsync_dir, fsync_file
from ldectl.store.metrics_log import effective_records
from ldectl.store.registry import Registry, Run

logger = logging.getLogger(__name__)

FILE_NAME = "metrics.h5"
FORMAT_NAME = "ldectl.metrics"
FORMAT_VERSION = "1.0"
ORDER = "_order"
_VERSION_RE = re.compile(r"^(\d+)\.(\d+)$")
_INT64 = (-(2**63), 2**63)


# ---------------------------------------------------------------------------
# write


def write_metrics_h5(path: Path, records: Sequence[Mapping[str, Any]], attrs: Mapping[str, str | int]) -> None:
    """Write ``records`` (already effective, in log order) to ``path`` atomically, with extra root ``attrs``."""
    path = Path(path)
    by_kind: dict[str, list[tuple[int, Mapping[str, Any]]]] = {}
    for position, record in enumerate(records):
        by_kind.setdefault(str(record.get("kind", "train")), []).append((position, record))
    for stale in path.parent.glob(f".{path.name}.*.tmp"):  # left by a rewrite that was killed
        stale.unlink(missing_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with _open(tmp, "w") as f:
            f.attrs.update({"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                            "ldectl_version": ldectl.__version__, "records": len(records), **attrs})
            for kind, rows in by_kind.items():
                group = f.create_group(_h5_name(kind), track_order=True)
                group.attrs.update({"kind": kind, "count": len(rows), "index": "frames"})
                fields = ["frames", *dict.fromkeys(k for _, r in rows for k in r if k not in ("kind", "frames"))]
                for name in fields:
                    data, value_type = _column([r.get(name) for _, r in rows])
                    dataset = group.create_dataset(_h5_name(name), data=data)
                    dataset.attrs.update({"field": name, "type": value_type})
                group.create_dataset(ORDER, data=np.array([p for p, _ in rows], dtype=np.int64))
        fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def rebuild_metrics_h5(run: Run) -> Path:
    """Rebuild ``<run>/metrics.h5`` from the run's ``metrics.jsonl``; returns its path."""
    source_bytes = run.metrics_path.stat().st_size if run.metrics_path.is_file() else 0
    records = effective_records(run.read_metrics())
    path = run.dir / FILE_NAME
    write_metrics_h5(path, records, {"run_id": run.id, "source": run.metrics_path.name, "source_bytes": source_bytes})
    return path


def is_current(run: Run) -> bool:
    """Whether ``metrics.h5`` exists, is of this format version and was built from the log as it is now."""
    path = run.dir / FILE_NAME
    if not path.is_file():
        return False
    try:
        with _open(path, "r") as f:
            built_from = f.attrs.get("source_bytes")
            version = f.attrs.get("format_version")
    except OSError:
        return False
    size = run.metrics_path.stat().st_size if run.metrics_path.is_file() else 0
    return version == FORMAT_VERSION and built_from == size


def reindex(registry: Registry) -> dict[str, Any]:
    """Rebuild ``index.sqlite`` and every stale ``metrics.h5`` (not those of running runs: their trainer does).

    Returns ``{"runs": indexed runs, "metrics_rebuilt": [run ids]}``.
    """
    count = registry.reindex()
    rebuilt = []
    for manifest in registry.list_runs():
        if manifest.get("status") == "running":
            continue
        run = registry.get(manifest["run_id"])
        if run.metrics_path.is_file() and not is_current(run):
            rebuild_metrics_h5(run)
            rebuilt.append(run.id)
    return {"runs": count, "metrics_rebuilt": rebuilt}


def _column(values: list[Any]) -> tuple[np.ndarray, str]:
    """One field of every record of a kind as an array, and the ``type`` of its JSON values."""
    present = [v for v in values if v is not None]
    complete = len(present) == len(values)
    value_type = _value_type(present, complete)
    if value_type in ("bool", "int") and complete:
        return np.array(values, dtype=bool if value_type == "bool" else np.int64), value_type
    if value_type in ("bool", "int", "float"):
        return np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64), value_type
    if value_type == "str":
        return np.array(values, dtype=h5py.string_dtype("utf-8")), value_type
    texts = [json.dumps(v, sort_keys=True) for v in values]
    return np.array(texts, dtype=h5py.string_dtype("utf-8")), "json"


def _value_type(present: list[Any], complete: bool) -> str:
    if not present:
        return "float"  # null everywhere (e.g. the noise during warm-up): NaN
    if all(isinstance(v, bool) for v in present):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) and _INT64[0] <= v < _INT64[1] for v in present):
        return "int"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return "float"
    if complete and all(isinstance(v, str) for v in present):
        return "str"
    return "json"


def _h5_name(name: str) -> str:
    """A log key as an HDF5 link name ('/' separates groups; '.' alone means the group itself)."""
    escaped = name.replace("%", "%25").replace("/", "%2F")
    if escaped.startswith("_"):  # leading underscores are the file's own (``_order``)
        escaped = "%5F" + escaped[1:]
    return "%2E" if escaped == "." else escaped or "%00"


# ---------------------------------------------------------------------------
# read


def read_columns(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every group of a ``metrics.h5`` as ``{kind: {field: array}}``, each with its ``_order`` array."""
    return {kind: {**{name: array for name, (array, _) in fields.items()}, ORDER: order}
            for kind, (fields, order) in _read(Path(path)).items()}


def read_records(path: Path) -> list[dict[str, Any]]:
    """The records of a ``metrics.h5`` in log order, as the log has them (missing fields and NaN read as None)."""
    rows: list[tuple[int, dict[str, Any]]] = []
    for kind, (fields, order) in _read(Path(path)).items():
        decoded = {name: [_decode(v, value_type) for v in array.tolist()] for name, (array, value_type) in fields.items()}
        for i, position in enumerate(order.tolist()):
            rows.append((position, {"kind": kind, **{name: values[i] for name, values in decoded.items()}}))
    return [record for _, record in sorted(rows, key=lambda row: row[0])]


def _read(path: Path) -> dict[str, tuple[dict[str, tuple[np.ndarray, str]], np.ndarray]]:
    """``{kind: ({field: (array, type)}, order)}`` of a checked ``metrics.h5``."""
    try:
        with _open(path, "r") as f:
            _check_format(f, str(path))
            kinds = {}
            for group in f.values():
                if not isinstance(group, h5py.Group):
                    continue
                fields = {
                    str(ds.attrs["field"]): (ds.asstr()[()] if ds.dtype.kind == "O" else ds[()], str(ds.attrs.get("type", "")))
                    for name, ds in group.items() if name != ORDER
                }
                kinds[str(group.attrs.get("kind", group.name.lstrip("/")))] = (fields, group[ORDER][()])
            return kinds
    except CheckpointError:
        raise
    except Exception as exc:  # h5py raises many types for damaged files
        raise CheckpointError(f"metrics file cannot be read: {exc}", str(path), "rebuild it with `ldectl runs reindex`") from exc


def _decode(value: Any, value_type: str) -> Any:
    """One stored value (a plain Python value from ``ndarray.tolist``) as the log had it."""
    if value_type == "json":
        return json.loads(value)
    if isinstance(value, float) and math.isnan(value):
        return None
    if value_type == "bool":
        return bool(value)
    if value_type == "int":
        return int(value)
    return value


def _check_format(f: h5py.File, where: str) -> None:
    name, version = f.attrs.get("format"), str(f.attrs.get("format_version", ""))
    if name != FORMAT_NAME:
        raise CheckpointError(f"not an ldectl metrics file (format attribute is {name!r})", where,
                              "pass a metrics.h5 written by ldectl")
    match = _VERSION_RE.match(version)
    if match is None or int(match.group(1)) > int(FORMAT_VERSION.split(".")[0]):
        raise CheckpointError(f"metrics format {version!r} is not one this ldectl reads ({FORMAT_VERSION})", where,
                              "upgrade ldectl, or rebuild the file with `ldectl runs reindex`")


def _open(path: Path, mode: str) -> h5py.File:
    # the file is replaced whole, never edited in place: HDF5's own locking only adds failures
    try:
        return h5py.File(path, mode, locking=False)
    except (TypeError, ValueError):
        return h5py.File(path, mode)
