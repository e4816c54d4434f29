"""The run registry: a directory of runs, each a folder of plain files.

This module owns the registry layout, run ids and labels, manifests, the
metrics log, checkpoint bookkeeping (pointers, verification before pruning)
and the paths handed out for eval records::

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

import copy
import hashlib
import json
import logging
import os
import re
import secrets
import shutil
import sqlite3
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import ldectl
from ldectl.bounded_read import UnreadableFile, read_bounded, read_bounded_stat
from ldectl.errors import CheckpointError, DiskError, RunNotFoundError, UsageError, clip_repr
from ldectl.names import LABEL_RE, LABEL_RULE, RUN_ID_RE, RUN_KEY_RE, label_problem
from ldectl.store.disk import writing
from ldectl.store.durable import atomic_write_text
from ldectl.store.faults import fault_point
from ldectl.store.index import RunIndex
from ldectl.store.manifest_check import check_manifest
from ldectl.store.writer_lock import WriterLock, writer_alive

logger = logging.getLogger(__name__)

REGISTRY_FORMAT_MAJOR = 1
FORMAT_TEXT = f"ldectl-registry {REGISTRY_FORMAT_MAJOR}"
MANIFEST_SCHEMA_VERSION = 1
RUN_STATUSES = ("created", "running", "interrupted", "finished", "failed", "pruned")

__all__ = ["LABEL_RE", "RUN_ID_RE", "RUN_KEY_RE", "RUN_STATUSES", "Registry", "Run", "new_run_id", "validate_label"]
_FORMAT_RE = re.compile(r"^ldectl-registry (\d+)(?:\.\d+)?\Z")
_STEP_FILE_RE = re.compile(r"^step_(\d+)\.h5\Z")
_CHECKPOINT_CHOICE_RE = re.compile(r"^step_(\d{1,19})\Z")
MAX_MANIFEST_BYTES = 64 * 2**20  # a manifest is kilobytes; thousands of evals stay far below this (ours)
MAX_METRICS_BYTES = 1 * 2**30  # metrics.jsonl of a very long run is megabytes (ours)
MAX_RUN_SPEC_BYTES = 4 * 2**20  # as for any spec file (ours)
# What a registry folder may hold before it has a FORMAT file (the repo ships
# registry/README.md); anything else means the user pointed at the wrong folder.
_REGISTRY_ENTRIES = frozenset(
    {"FORMAT", "runs", "README.md", ".gitignore", ".gitkeep", "index.sqlite", "tune"}
    | {f"index.sqlite{s}" for s in ("-wal", "-shm", "-journal")}
)
_IMMUTABLE_KEYS = frozenset({"schema_version", "run_id", "created_at", "run_key", "spec_hash"})
_FIX_LIST = "list runs with `ldectl runs list`"
REGISTRY_ENV_VAR = "LDECTL_REGISTRY"  # names the registry folder when set
DEFAULT_REGISTRY_DIR = "registry"  # the registry folder otherwise, relative to the working directory


def default_registry_root(environ: Mapping[str, str] | None = None) -> Path:
    """``$LDECTL_REGISTRY`` if set and non-empty, else ``./registry``."""
    env = os.environ if environ is None else environ
    value = env.get(REGISTRY_ENV_VAR, "").strip()
    return Path(value).expanduser() if value else Path(DEFAULT_REGISTRY_DIR)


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
            _write_once_text(run_dir / "spec.yaml", spec_text)
        stamp = _iso(now)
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
            atomic_write_text(run_dir / "manifest.json", _dump_manifest(manifest))
            file_stamp = _stamp(os.stat(run_dir / "manifest.json"))
        fault_point("run.created", run_dir)
        self.index.upsert(manifest, file_stamp)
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
        return [_live_status(manifest, self.runs_dir / manifest["run_id"]) for manifest in manifests]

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
                    stamps[entry.name] = _stamp(os.stat(os.path.join(entry.path, "manifest.json")))
                except OSError:
                    continue  # a run being created, or a stray folder
        return stamps

    def _read_manifests(self, stamps: Mapping[str, str]) -> list[tuple[dict[str, Any], str]]:
        rows = []
        for run_id in sorted(stamps):
            try:
                manifest, stamp = _read_manifest(self.runs_dir / run_id / "manifest.json")
            except (CheckpointError, OSError) as exc:  # reported by `runs list` (store.recovery.damaged_runs)
                logger.info("skipping run %s: %s", run_id, exc)
                continue
            if manifest.get("run_id") != run_id:
                logger.info("skipping run %s: its manifest names run %s", run_id, clip_repr(manifest.get("run_id")))
                continue
            rows.append((manifest, stamp))
        return rows


class Run:
    """One run folder. Get one from :meth:`Registry.new_run` or :meth:`Registry.get`."""

    def __init__(self, registry: Registry, run_id: str, manifest: dict[str, Any]) -> None:
        self.registry = registry
        self.id = run_id
        self.dir = registry.runs_dir / run_id
        self._manifest = manifest

    @classmethod
    def load(cls, registry: Registry, run_id: str) -> Run:
        path = registry.runs_dir / run_id / "manifest.json"
        if not os.path.lexists(path):
            raise CheckpointError(
                f"run {run_id} has no manifest.json (its creation was interrupted)",
                str(path.parent),
                f"remove it with `ldectl runs rm {run_id}`",
            )
        manifest, _ = _read_manifest(path)
        return cls(registry, run_id, manifest)

    @property
    def manifest(self) -> dict[str, Any]:
        """A copy of the manifest as last read or written by this object."""
        return copy.deepcopy(self._manifest)

    @property
    def manifest_path(self) -> Path:
        return self.dir / "manifest.json"

    @property
    def metrics_path(self) -> Path:
        return self.dir / "metrics.jsonl"

    def refresh(self) -> dict[str, Any]:
        """Re-read the manifest from disk (another process may have updated it)."""
        self._manifest, _ = _read_manifest(self.manifest_path)
        return self.manifest

    def spec_text(self) -> str:
        path = self.dir / "spec.yaml"
        try:
            return read_bounded(path, MAX_RUN_SPEC_BYTES).decode("utf-8")
        except (UnreadableFile, UnicodeDecodeError) as exc:
            raise CheckpointError(f"the run's spec.yaml cannot be read: {exc}", str(path), "retrain the run") from None

    def status(self) -> str:
        """The run's status as the registry shows it: a ``running`` run whose writer died is ``interrupted``."""
        return str(_live_status(self._manifest, self.dir)["status"])

    def writer_lock(self) -> WriterLock:
        """The run's writer lock (not yet taken): ``with run.writer_lock(): ...`` while writing the run."""
        return WriterLock(self.dir, self.id)

    # -- manifest -----------------------------------------------------------

    def update_manifest(self, **changes: Any) -> dict[str, Any]:
        """Apply ``changes`` to the manifest on disk and replace it atomically.

        ``schema_version``, ``run_id``, ``created_at``, ``run_key`` and
        ``spec_hash`` are fixed at creation; ``status`` must be one of
        :data:`RUN_STATUSES`. Other keys are stored as given (JSON values).
        """
        fixed = sorted(_IMMUTABLE_KEYS & changes.keys())
        if fixed:
            raise ValueError(f"manifest keys {fixed} are fixed when the run is created")
        if "status" in changes and changes["status"] not in RUN_STATUSES:
            raise ValueError(f"run status {changes['status']!r} is not one of {RUN_STATUSES}")
        if "step" in changes and (isinstance(changes["step"], bool) or not isinstance(changes["step"], int)):
            raise ValueError(f"step {changes['step']!r} is not an integer")
        if "name" in changes and changes["name"] is not None:
            validate_label(changes["name"])
        return self._modify(lambda manifest: manifest.update(changes))

    def _modify(self, change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
        # Read-modify-write under the run's lock, so an `eval` recording its
        # result cannot lose an update the trainer makes at the same moment.
        with writing(self.manifest_path, f"update the manifest of run {self.id}"), _locked(self.dir / ".manifest.lock"):
            manifest, _ = _read_manifest(self.manifest_path)
            change(manifest)
            manifest["updated_at"] = _iso(self.registry.clock())
            atomic_write_text(self.manifest_path, _dump_manifest(manifest))
            stamp = _stamp(os.stat(self.manifest_path))
        fault_point("manifest.updated", self.manifest_path)
        self._manifest = manifest
        self.registry.index.upsert(manifest, stamp)
        return self.manifest

    # -- metrics ------------------------------------------------------------

    def append_metrics(self, record: Mapping[str, Any]) -> None:
        """Append one JSON line to ``metrics.jsonl`` and flush it."""
        if not isinstance(record, Mapping):
            raise TypeError(f"a metrics record is a mapping, not a {type(record).__name__}")
        line = json.dumps(dict(record), default=_json_default).encode() + b"\n"
        with writing(self.metrics_path, f"append to the training log of run {self.id}"), open(self.metrics_path, "a+b") as f:
            size = f.seek(0, os.SEEK_END)
            if size:
                f.seek(size - 1)
                if f.read(1) != b"\n":
                    line = b"\n" + line  # seal off a line cut short by a crash
            f.write(line)
            f.flush()

    def read_metrics(self) -> list[dict[str, Any]]:
        """Every record in ``metrics.jsonl``; a truncated last line is dropped."""
        try:
            data = read_bounded(self.metrics_path, MAX_METRICS_BYTES)
        except UnreadableFile as exc:
            if exc.missing:
                return []
            raise CheckpointError(f"the training log cannot be read: {exc.reason}", str(self.metrics_path),
                                  "restore the file or remove it") from None
        lines = data.split(b"\n")
        records = []
        for number, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            try:
                record = json.loads(raw)
            except (ValueError, RecursionError):
                if number < len(lines):  # not the unterminated tail: worth a word
                    logger.warning("skipping unreadable line %d of %s", number, self.metrics_path)
                continue
            if isinstance(record, dict):
                records.append(record)
        return records

    # -- checkpoints --------------------------------------------------------

    def checkpoint_path(self, step: int) -> Path:
        """Where the checkpoint for ``step`` is written (``checkpoints/step_<step>.h5``)."""
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"checkpoint step {step!r} is not a non-negative integer")
        folder = self.dir / "checkpoints"
        with writing(folder, f"create the checkpoints folder of run {self.id}"):
            folder.mkdir(exist_ok=True)
        return folder / f"step_{step}.h5"

    def record_checkpoint(
        self,
        step: int,
        path: Path,
        *,
        best: bool,
        score: float | None = None,
        keep_last: int = 3,
    ) -> None:
        """Verify a freshly written checkpoint, point ``last`` (and ``best``) at it,
        then prune step files other than the newest ``keep_last`` and ``best``.

        Nothing is pruned or repointed unless the new file loads and its content
        hash matches; its ``step`` and ``run_id`` attributes, when present, must
        agree with this run.
        """
        from ldectl.store.checkpoint import load_checkpoint  # torch only when needed

        if keep_last < 1:
            raise ValueError(f"keep_last {keep_last} must be at least 1")
        path = self._inside(Path(path), "checkpoints")
        checkpoint = load_checkpoint(path)
        for attr, expected in (("step", step), ("run_id", self.id)):
            if attr in checkpoint.attrs and checkpoint.attrs[attr] != expected:
                raise CheckpointError(
                    f"checkpoint {attr} is {checkpoint.attrs[attr]!r}, expected {expected!r}",
                    str(path),
                    "record the checkpoint with the run and step that wrote it",
                )
        relative = f"checkpoints/{path.name}"

        def point_at_new_file(manifest: dict[str, Any]) -> None:
            pointers = dict(manifest.get("checkpoints") or {})
            pointers["last"] = relative
            if best:
                pointers["best"] = relative
                manifest["best_score"] = score
            manifest["checkpoints"] = pointers
            manifest["step"] = step

        self._modify(point_at_new_file)
        fault_point("checkpoint.recorded", path)
        self._prune_checkpoints(keep_last, upto_step=step)

    def _prune_checkpoints(self, keep_last: int, *, upto_step: int) -> None:
        pointers = self._manifest.get("checkpoints") or {}
        protected = {Path(p).name for p in (pointers.get("last"), pointers.get("best")) if p}
        # Files past the recorded step were never recorded (a crash between save and
        # record); they are left for discard_unrecorded_checkpoints, not counted here.
        recorded = sorted((s, p) for s, p in self._step_files() if s <= upto_step)
        keep = protected | {p.name for _, p in recorded[-keep_last:]}
        for _, file in recorded:
            if file.name not in keep:
                file.unlink(missing_ok=True)

    def discard_unrecorded_checkpoints(self) -> list[Path]:
        """Delete step files beyond the manifest's ``last`` checkpoint and stray
        ``.tmp`` files: left by a crash, they would block the resumed run from
        writing those steps again. Call it when resuming."""
        last = (self.refresh().get("checkpoints") or {}).get("last")
        match = _STEP_FILE_RE.match(Path(last).name) if last else None
        last_step = int(match.group(1)) if match else -1
        removed = [p for s, p in self._step_files() if s > last_step]
        removed += sorted((self.dir / "checkpoints").glob("*.tmp"))
        with writing(self.dir / "checkpoints", f"remove unrecorded checkpoints of run {self.id}"):
            for file in removed:
                file.unlink(missing_ok=True)
        return removed

    def _step_files(self) -> list[tuple[int, Path]]:
        folder = self.dir / "checkpoints"
        if not folder.is_dir():
            return []
        found = [(_STEP_FILE_RE.match(p.name), p) for p in folder.iterdir()]
        return sorted((int(m.group(1)), p) for m, p in found if m)

    def checkpoint_steps(self) -> list[int]:
        """The steps of the checkpoint files in the run folder, oldest first."""
        return [step for step, _ in self._step_files()]

    def resolve_checkpoint(self, which: Literal["best", "last"] | str = "last") -> Path:
        """The ``best`` or ``last`` checkpoint file (``best`` falls back to ``last``
        for a run that never scored one), or ``step_<n>``: the file of step n, to
        fly or resume an older intact checkpoint when ``last`` is damaged."""
        if not isinstance(which, str) or (which not in ("best", "last") and not _CHECKPOINT_CHOICE_RE.match(which)):
            raise UsageError(f"checkpoint {clip_repr(which)} is not best, last or step_<n>", "--checkpoint",
                             "pass best, last, or step_N for a file listed by `ldectl runs show RUN_ID`")
        if which.startswith("step_"):
            path = self.dir / "checkpoints" / f"{which}.h5"
            if not path.is_file():
                steps = ", ".join(f"step_{s}" for s in self.checkpoint_steps()) or "none"
                raise CheckpointError(f"run {self.id} has no checkpoint {which}", str(path.parent), f"its checkpoints: {steps}")
            return path
        pointers = self.refresh().get("checkpoints") or {}
        relative = pointers.get(which) or pointers.get("last")
        if not relative:
            raise CheckpointError(f"run {self.id} has no checkpoint yet", str(self.dir), "train it until it writes one")
        path = self._inside(self.dir / relative, "checkpoints")
        if not path.is_file():
            raise CheckpointError(
                f"the {which} checkpoint of run {self.id} is missing",
                str(path),
                "the run folder was changed by hand; resume or retrain the run",
            )
        return path

    # -- evals --------------------------------------------------------------

    def new_eval_path(self) -> tuple[str, Path]:
        """A fresh ``(eval_id, evals/<eval_id>.h5)`` for an evaluation to write."""
        folder = self.dir / "evals"
        with writing(folder, f"create the evals folder of run {self.id}"):
            folder.mkdir(exist_ok=True)
        while True:
            eval_id = new_run_id(self.registry.clock())
            path = folder / f"{eval_id}.h5"
            if not path.exists():
                return eval_id, path

    def record_eval(self, eval_id: str, path: Path, meta: Mapping[str, Any]) -> None:
        """List a written eval file in the manifest with ``meta`` (scenario,
        formation, episodes, seed, random, summary, ...); re-recording an
        eval id replaces its entry."""
        if not RUN_ID_RE.match(eval_id):
            raise ValueError(f"eval id {eval_id!r} was not made by new_eval_path")
        path = self._inside(Path(path), "evals")
        if not path.is_file():
            raise CheckpointError("eval file is missing", str(path), "write the eval records before recording them")
        entry = {
            **dict(meta),
            "eval_id": eval_id,
            "path": f"evals/{path.name}",
            "created_at": _iso(self.registry.clock()),
        }

        def add_entry(manifest: dict[str, Any]) -> None:
            evals = [e for e in manifest.get("evals") or [] if e.get("eval_id") != eval_id]
            manifest["evals"] = [*evals, entry]

        self._modify(add_entry)

    def _inside(self, path: Path, folder: str) -> Path:
        """``path``, refused unless it is a file directly inside this run's ``folder``."""
        resolved = path.resolve()
        if resolved.parent != (self.dir / folder).resolve():
            raise CheckpointError(
                f"{path} is not inside run {self.id}'s {folder}/ folder",
                str(path),
                f"use the path the run hands out for its {folder}",
            )
        return resolved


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


def _read_manifest(path: Path) -> tuple[dict[str, Any], str]:
    """The manifest and the stamp of the very file it was read from, its fields checked (see
    :mod:`ldectl.store.manifest_check`); every refusal is a CheckpointError naming the file."""
    try:
        data, st = read_bounded_stat(path, MAX_MANIFEST_BYTES)
    except UnreadableFile as exc:
        raise CheckpointError(f"manifest cannot be read: {exc.reason}", str(path), "restore the file") from None
    stamp = _stamp(st)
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


def _live_status(manifest: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """``manifest``, or a copy saying ``interrupted`` (and ``stale_lock``) when it says ``running`` but its writer is gone."""
    if manifest.get("status") != "running" or writer_alive(run_dir) is not False:
        return manifest
    return {**manifest, "status": "interrupted", "stale_lock": True}


def _stamp(st: os.stat_result) -> str:
    return f"{st.st_mtime_ns}:{st.st_ino}:{st.st_size}"


def _dump_manifest(manifest: Mapping[str, Any]) -> str:
    return json.dumps(manifest, indent=2, default=_json_default) + "\n"


def _json_default(value: object) -> object:
    """Numpy scalars and one-element tensors, as plain numbers."""
    item = getattr(value, "item", None)
    if callable(item):
        try:
            return item()
        except (TypeError, ValueError, RuntimeError):
            pass
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _iso(moment: datetime) -> str:
    return moment.astimezone(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _write_once_text(path: Path, text: str) -> None:
    try:
        with open(path, "x", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except FileExistsError as exc:
        raise CheckpointError(f"{path.name} exists and is written once", str(path), "") from exc




@contextmanager
def _locked(lock_path: Path) -> Iterator[None]:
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
