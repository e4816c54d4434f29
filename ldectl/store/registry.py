"""The run registry: a directory of runs, each a folder of plain files.

This module owns the registry layout: creating, finding, listing and
removing runs. One run folder (its manifest, metrics log, checkpoint
bookkeeping and eval paths) is a :class:`~ldectl.store.run.Run`; run ids,
labels and the manifest's file format are in :mod:`ldectl.store.run_files`::

    <root>/FORMAT                         "ldectl-registry 1"
    <root>/index.sqlite                   cache, see ldectl.store.index
    <root>/runs/<run_id>/manifest.json    replaced atomically under .manifest.lock
    <root>/runs/<run_id>/spec.yaml        written once
    <root>/runs/<run_id>/metrics.jsonl    append-only
    <root>/runs/<run_id>/checkpoints/step_<n>.h5
    <root>/runs/<run_id>/evals/<eval_id>.h5

Files are the source of truth. A process writes only inside the run folders
it created (plus the shared index, whose failures are only logged), so many
jobs can share one registry. Run ids look like ``20261213T165100Z-1f43a9``
(see :func:`new_run_id`): they sort by creation time to the millisecond, and
uniqueness comes from ``mkdir`` refusing an existing folder.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import secrets
import shutil
import sqlite3
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import ldectl
from ldectl.bounded_read import UnreadableFile, read_bounded
from ldectl.errors import CheckpointError, DiskError, RunNotFoundError, UsageError, clip_repr
from ldectl.names import LABEL_RE, RUN_ID_RE, RUN_KEY_RE
from ldectl.store.disk import writing
from ldectl.store.durable import atomic_write_text
from ldectl.store.faults import fault_point
from ldectl.store.index import RunIndex
from ldectl.store.run import Run
from ldectl.store.run_files import (
    MANIFEST_SCHEMA_VERSION,
    RUN_STATUSES,
    dump_manifest,
    file_stamp,
    iso_time,
    live_status,
    new_run_id,
    read_manifest,
    validate_label,
    write_once_text,
)
from ldectl.store.writer_lock import WriterLock

logger = logging.getLogger(__name__)

REGISTRY_FORMAT_MAJOR = 1
FORMAT_TEXT = f"ldectl-registry {REGISTRY_FORMAT_MAJOR}"

__all__ = ["LABEL_RE", "RUN_ID_RE", "RUN_KEY_RE", "RUN_STATUSES", "Registry", "Run", "new_run_id", "validate_label"]
_FORMAT_RE = re.compile(r"^ldectl-registry (\d+)(?:\.\d+)?\Z")
# What a registry folder may hold before it has a FORMAT file (the repo ships
# registry/README.md); anything else means the user pointed at the wrong folder.
_REGISTRY_ENTRIES = frozenset(
    {"FORMAT", "runs", "README.md", ".gitignore", ".gitkeep", "index.sqlite", "tune"}
    | {f"index.sqlite{s}" for s in ("-wal", "-shm", "-journal")}
)
_FIX_LIST = "list runs with `ldectl runs list`"
REGISTRY_ENV_VAR = "LDECTL_REGISTRY"  # names the registry folder when set
DEFAULT_REGISTRY_DIR = "registry"  # the registry folder otherwise, relative to the working directory


def default_registry_root(environ: Mapping[str, str] | None = None) -> Path:
    """``$LDECTL_REGISTRY`` if set and non-empty, else ``./registry``."""
    env = os.environ if environ is None else environ
    value = env.get(REGISTRY_ENV_VAR, "").strip()
    return Path(value).expanduser() if value else Path(DEFAULT_REGISTRY_DIR)


class Registry:
    """A registry rooted at ``root`` (default :func:`default_registry_root`)."""

    def __init__(
        self,
        root: Path | str | None = None,
        *,
        clock: Callable[[], datetime] | None = None,
    ) -> None:
        self.root = Path(root) if root is not None else default_registry_root()
        self.runs_dir = self.root / "runs"
        self.index = RunIndex(self.root / "index.sqlite")
        self.clock: Callable[[], datetime] = clock or (lambda: datetime.now(timezone.utc))
        self._checked = False

    # -- opening ------------------------------------------------------------

    def open(self, *, create: bool = True) -> Registry:
        """Check the FORMAT marker; with ``create``, make the folder and marker if missing.

        Refused (CheckpointError): a FORMAT of another major version, or a
        non-empty folder without FORMAT that holds things a registry does not.
        Without ``create``, a missing folder is RunNotFoundError (exit 5 in every
        command: no registry, so no run of that name).
        """
        where = str(self.root)
        if not self.root.exists():
            if not create:
                raise RunNotFoundError("registry not found", where, "pass --registry DIR, or train a run to create it")
            with writing(self.root, "create the registry folder"):
                self.root.mkdir(parents=True, exist_ok=True)
        if not self.root.is_dir():
            raise CheckpointError("registry root is not a directory", where, "pass a directory to --registry")
        marker = self.root / "FORMAT"
        if marker.is_file():
            _check_marker(marker)
        else:
            foreign = sorted(p.name for p in self.root.iterdir() if not _allowed_before_marker(p.name))
            if foreign:
                raise CheckpointError(
                    f"directory is not an ldectl registry (no FORMAT file; it holds {', '.join(foreign[:5])})",
                    where,
                    "pass an empty directory or an existing registry to --registry",
                )
            if create:
                with writing(marker, "create the registry"):
                    atomic_write_text(marker, FORMAT_TEXT + "\n")
        self._checked = True
        return self

    def _ensure_open(self) -> None:
        if not self._checked:
            self.open(create=False)

    # -- runs ---------------------------------------------------------------

    def new_run(
        self,
        *,
        spec_text: str,
        name: str | None,
        algo: str,
        scenario: str,
        formation: str,
        seed: int,
        run_key: str | None = None,
    ) -> Run:
        """Create a run folder with its spec and first manifest."""
        if name is not None:
            validate_label(name)
        if run_key is not None and (not isinstance(run_key, str) or not RUN_KEY_RE.match(run_key)):
            raise UsageError(f"run key {clip_repr(run_key)} is invalid", "run_key", f"match {RUN_KEY_RE.pattern}")
        if isinstance(seed, bool) or not isinstance(seed, int) or not -(2**63) <= seed < 2**63:
            raise UsageError(f"seed {clip_repr(seed)} is not a 64-bit integer", "--seed", "pass an integer seed")
        for field_name, value in (("algo", algo), ("scenario", scenario), ("formation", formation)):
            if not isinstance(value, str) or not value:
                raise UsageError(f"{field_name} {clip_repr(value)} is not a non-empty string", field_name, "")
        self.open(create=True)
        if run_key is not None and (existing := self.find_by_key(run_key)) is not None:
            raise UsageError(
                f"run key {run_key!r} already belongs to run {existing.id}",
                str(self.root),
                f"resume it with `--resume {existing.id}`",
            )

        with writing(self.runs_dir, "create a run folder"):
            self.runs_dir.mkdir(exist_ok=True)
            for _ in range(64):
                now = self.clock()
                run_id = new_run_id(now)
                run_dir = self.runs_dir / run_id
                try:
                    run_dir.mkdir(exist_ok=False)
                    break
                except FileExistsError:
                    continue
            else:
                raise CheckpointError("cannot allocate a unique run id", str(self.runs_dir), "retry the command")
        fault_point("run.folder_created", run_dir)

        with writing(run_dir, "write the new run's files"):
            (run_dir / "checkpoints").mkdir()
            (run_dir / "evals").mkdir()
            write_once_text(run_dir / "spec.yaml", spec_text)
        stamp = iso_time(now)
        manifest: dict[str, Any] = {
            "schema_version": MANIFEST_SCHEMA_VERSION,
            "run_id": run_id,
            "name": name,
            "algo": algo,
            "scenario": scenario,
            "formation": formation,
            "seed": seed,
            "run_key": run_key,
            "status": "created",
            "created_at": stamp,
            "updated_at": stamp,
            "step": 0,
            "checkpoints": {"last": None, "best": None},
            "best_score": None,
            "final_metrics": None,
            "evals": [],
            "spec_hash": hashlib.sha256(spec_text.encode()).hexdigest(),
            "ldectl_version": ldectl.__version__,
        }
        with writing(run_dir / "manifest.json", "write the new run's manifest"):
            atomic_write_text(run_dir / "manifest.json", dump_manifest(manifest))
            filefile_stamp = file_stamp(os.stat(run_dir / "manifest.json"))
        fault_point("run.created", run_dir)
        self.index.upsert(manifest, filefile_stamp)
        return Run(self, run_id, manifest)

    def get(self, run_id_or_name: str) -> Run:
        """The run with this exact id, else the one run with this label."""
        self._ensure_open()
        ref = run_id_or_name
        if isinstance(ref, str) and RUN_ID_RE.match(ref) and (self.runs_dir / ref).is_dir():
            return Run.load(self, ref)
        if isinstance(ref, str) and LABEL_RE.match(ref):
            ids = [m["run_id"] for m in self.list_runs() if m.get("name") == ref]
            if len(ids) == 1:
                return Run.load(self, ids[0])
            if ids:
                raise UsageError(
                    f"label {ref!r} names {len(ids)} runs: {', '.join(ids)}",
                    str(self.root),
                    "pass one of the run ids instead",
                )
        raise RunNotFoundError(f"run {ref!r} not found", str(self.root), _FIX_LIST)

    def find_by_key(self, run_key: str) -> Run | None:
        """The run created with this ``run_key`` (the oldest, should there be several)."""
        ids = [m["run_id"] for m in self.list_runs() if m.get("run_key") == run_key]
        if len(ids) > 1:
            logger.warning("run key %r belongs to several runs %s; using the oldest", run_key, ids)
        return Run.load(self, ids[0]) if ids else None

    def list_runs(self) -> list[dict[str, Any]]:
        """Every readable manifest, sorted by run id, with a dead writer's ``running`` shown as ``interrupted``.

        Served from the index when its stamps match the manifests on disk;
        otherwise the manifests are read and the index rebuilt from them (a
        failed rebuild is only logged). A run whose manifest says ``running``
        while no process holds its writer lock (see :mod:`ldectl.store.writer_lock`)
        lists as ``interrupted``, with ``"stale_lock": true``.
        """
        self._ensure_open()
        if not self.runs_dir.is_dir():
            return []
        on_disk = self._manifest_stamps()
        manifests = self.index.manifests() if self.index.stamps() == on_disk else None
        if manifests is None:
            rows = self._read_manifests(on_disk)
            try:
                self.index.rebuild(rows)
            except sqlite3.Error as exc:
                logger.warning("cannot rebuild run index %s: %s", self.index.path, exc)
            manifests = [manifest for manifest, _ in rows]
        return [live_status(manifest, self.runs_dir / manifest["run_id"]) for manifest in manifests]

    def reindex(self) -> int:
        """Rebuild ``index.sqlite`` from the manifests; returns the number of runs indexed."""
        self._ensure_open()
        rows = self._read_manifests(self._manifest_stamps())
        try:
            self.index.rebuild(rows)
        except sqlite3.Error as exc:
            if not os.access(self.root, os.W_OK):  # a read-only filesystem or a folder this user cannot write
                raise DiskError(f"cannot rebuild the run index: the registry is read-only ({exc})", str(self.root),
                                "remount it read-write, or run the command as a user who can write it") from exc
            raise CheckpointError(
                f"cannot rebuild the run index: {exc}",
                str(self.index.path),
                "check that the registry is writable, or delete index.sqlite",
            ) from exc
        return len(rows)

    def resolve_id(self, run_id_or_name: str) -> str:
        """The run id ``run_id_or_name`` names, without reading its manifest when it is the id of a folder
        (so a run whose creation was cut short, or whose manifest is damaged, can still be named)."""
        self._ensure_open()
        ref = run_id_or_name
        if isinstance(ref, str) and RUN_ID_RE.match(ref) and (self.runs_dir / ref).is_dir():
            return ref
        return self.get(ref).id

    def remove(self, run_id_or_name: str) -> str:
        """Delete a run's folder (by id, or by a unique label); returns the run id.

        A folder without a readable manifest is removed too (by id). A run a
        live process is writing is refused (:class:`~ldectl.store.writer_lock.RunBusyError`).
        """
        run_id = self.resolve_id(run_id_or_name)
        run_dir = self.runs_dir / run_id
        # Hold the writer lock while deleting, so no trainer starts on a half-deleted run.
        with WriterLock(run_dir, run_id), writing(run_dir, f"remove run {run_id}"):
            # Rename first so that a half-finished delete never looks like a run.
            doomed = self.runs_dir / f".removing-{run_id}-{secrets.token_hex(4)}"
            os.rename(run_dir, doomed)
        shutil.rmtree(doomed, ignore_errors=True)
        self.index.delete(run_id)
        return run_id

    def _manifest_stamps(self) -> dict[str, str]:
        stamps = {}
        if not self.runs_dir.is_dir():
            return stamps
        for entry in os.scandir(self.runs_dir):
            if RUN_ID_RE.match(entry.name):
                try:
                    stamps[entry.name] = file_stamp(os.stat(os.path.join(entry.path, "manifest.json")))
                except OSError:
                    continue  # a run being created, or a stray folder
        return stamps

    def _read_manifests(self, stamps: Mapping[str, str]) -> list[tuple[dict[str, Any], str]]:
        rows = []
        for run_id in sorted(stamps):
            try:
                manifest, stamp = read_manifest(self.runs_dir / run_id / "manifest.json")
            except (CheckpointError, OSError) as exc:  # reported by `runs list` (store.recovery.damaged_runs)
                logger.info("skipping run %s: %s", run_id, exc)
                continue
            if manifest.get("run_id") != run_id:
                logger.info("skipping run %s: its manifest names run %s", run_id, clip_repr(manifest.get("run_id")))
                continue
            rows.append((manifest, stamp))
        return rows


# ---------------------------------------------------------------------------
# files


def _check_marker(marker: Path) -> None:
    try:
        text = read_bounded(marker, 256).decode("utf-8", errors="replace").strip()
    except UnreadableFile as exc:
        raise CheckpointError(f"the registry's FORMAT file cannot be read: {exc.reason}", str(marker),
                              f"restore it to {FORMAT_TEXT!r} or pass another --registry") from None
    match = _FORMAT_RE.match(text)
    if match is None:
        raise CheckpointError(
            f"FORMAT says {text[:40]!r}, not an ldectl registry version",
            str(marker),
            f"restore it to {FORMAT_TEXT!r} or pass another --registry",
        )
    major = int(match.group(1))
    if major > REGISTRY_FORMAT_MAJOR:
        raise CheckpointError(
            f"registry format {major} is newer than this ldectl (registry {REGISTRY_FORMAT_MAJOR})",
            str(marker),
            "upgrade ldectl",
        )
    if major < REGISTRY_FORMAT_MAJOR:
        raise CheckpointError(
            f"registry format {major} is older than this ldectl supports ({REGISTRY_FORMAT_MAJOR})",
            str(marker),
            "use the ldectl version that wrote it, or start a new registry",
        )


def _allowed_before_marker(name: str) -> bool:
    return name in _REGISTRY_ENTRIES or (name.startswith(".FORMAT.") and name.endswith(".tmp"))
