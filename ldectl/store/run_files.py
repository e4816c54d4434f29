"""The files of a run folder and the names in them: run ids, labels, and the manifest read and written whole.

Shared by :mod:`ldectl.store.registry` (the folder of runs) and
:mod:`ldectl.store.run` (one run): the manifest is read with its size bounded
and its fields checked (:mod:`ldectl.store.manifest_check`), written as
indented JSON, and updated under a POSIX lock on ``.manifest.lock``.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ldectl.bounded_read import UnreadableFile, read_bounded_stat
from ldectl.errors import CheckpointError, UsageError, clip_repr
from ldectl.names import LABEL_RULE, label_problem
from ldectl.store.manifest_check import check_manifest
from ldectl.store.writer_lock import writer_alive

logger = logging.getLogger(__name__)

MANIFEST_SCHEMA_VERSION = 1
RUN_STATUSES = ("created", "running", "interrupted", "finished", "failed", "pruned")
MAX_MANIFEST_BYTES = 64 * 2**20  # a manifest is kilobytes; thousands of evals stay far below this (ours)
MAX_METRICS_BYTES = 1 * 2**30  # metrics.jsonl of a very long run is megabytes (ours)
MAX_RUN_SPEC_BYTES = 4 * 2**20  # as for any spec file (ours)


def new_run_id(now: datetime) -> str:
    """A fresh id for ``now``: ``YYYYMMDDTHHMMSSZ-mmmrrr``, the UTC second, then
    the millisecond as three hex digits (000-3e7, so ids sort by time to the
    millisecond) and three random hex digits. Callers make ids unique by
    creating the folder exclusively and retrying on a collision."""
    utc = now.astimezone(timezone.utc)
    return f"{utc:%Y%m%dT%H%M%SZ}-{utc.microsecond // 1000:03x}{secrets.randbelow(4096):03x}"


def validate_label(name: str) -> str:
    """Return ``name`` if it is a valid user label (see :mod:`ldectl.names`), else raise UsageError."""
    problem = label_problem(name)
    if problem == "looks like a run id":
        raise UsageError(f"run label {clip_repr(name)} looks like a run id", "--name", "pick a label that is not a run id")
    if problem is not None:
        raise UsageError(f"run label {clip_repr(name)} is invalid", "--name", LABEL_RULE)
    return name


def read_manifest(path: Path) -> tuple[dict[str, Any], str]:
    """The manifest and the stamp of the very file it was read from, its fields checked (see
    :mod:`ldectl.store.manifest_check`); every refusal is a CheckpointError naming the file."""
    try:
        data, st = read_bounded_stat(path, MAX_MANIFEST_BYTES)
    except UnreadableFile as exc:
        raise CheckpointError(f"manifest cannot be read: {exc.reason}", str(path), "restore the file") from None
    stamp = file_stamp(st)
    try:
        manifest = json.loads(data)
    except (ValueError, RecursionError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise CheckpointError(f"manifest is not valid JSON: {reason}", str(path), "restore the file") from None
    if not isinstance(manifest, dict):
        raise CheckpointError("manifest is not a JSON object", str(path), "restore the file")
    version = manifest.get("schema_version")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= MANIFEST_SCHEMA_VERSION:
        raise CheckpointError(
            f"manifest schema_version {clip_repr(version)} is not supported (this ldectl reads {MANIFEST_SCHEMA_VERSION})",
            str(path),
            "upgrade ldectl",
        )
    check_manifest(manifest, str(path), RUN_STATUSES)
    return manifest, stamp


def live_status(manifest: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """``manifest``, or a copy saying ``interrupted`` (and ``stale_lock``) when it says ``running`` but its writer is gone."""
    if manifest.get("status") != "running" or writer_alive(run_dir) is not False:
        return manifest
    return {**manifest, "status": "interrupted", "stale_lock": True}


def file_stamp(st: os.stat_result) -> str:
    return f"{st.st_mtime_ns}:{st.st_ino}:{st.st_size}"


def dump_manifest(manifest: Mapping[str, Any]) -> str:
    return json.dumps(manifest, indent=2, default=json_default) + "\n"


def json_default(value: object) -> object:
    """Numpy scalars and one-element tensors, as plain numbers."""
    item = getattr(value, "item", None)
    if callable(item):
        try:
            return item()
        except (TypeError, ValueError, RuntimeError):
            pass
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def iso_time(moment: datetime) -> str:
    return moment.astimezone(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def write_once_text(path: Path, text: str) -> None:
    try:
        with open(path, "x", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except FileExistsError as exc:
        raise CheckpointError(f"{path.name} exists and is written once", str(path), "") from exc




@contextmanager
def locked(lock_path: Path) -> Iterator[None]:
    """An exclusive POSIX lock on ``lock_path`` where the platform offers one."""
    try:
        import fcntl
    except ImportError:  # Windows: one writer per run folder is the rule anyway
        yield
        return
    with open(lock_path, "a") as f:
        try:
            fcntl.lockf(f, fcntl.LOCK_EX)
            held = True
        except OSError as exc:  # e.g. ENOLCK on a network filesystem without lockd
            logger.warning("cannot lock %s (%s); updating without the lock", lock_path, exc)
            held = False
        try:
            yield
        finally:
            if held:
                fcntl.lockf(f, fcntl.LOCK_UN)

