"""One run folder: its manifest, metrics log, checkpoint bookkeeping and the paths handed out for eval records.

Get a :class:`Run` from :meth:`ldectl.store.registry.Registry.new_run` or
:meth:`~ldectl.store.registry.Registry.get`; the folder's layout is
described in :mod:`ldectl.store.registry`.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ldectl.bounded_read import UnreadableFile, read_bounded
from ldectl.errors import CheckpointError, UsageError, clip_repr
from ldectl.names import RUN_ID_RE
from ldectl.store.disk import writing
from ldectl.store.durable import atomic_write_text
from ldectl.store.faults import fault_point
from ldectl.store.run_files import (
    MAX_METRICS_BYTES,
    MAX_RUN_SPEC_BYTES,
    RUN_STATUSES,
    dump_manifest,
    file_stamp,
    iso_time,
    json_default,
    live_status,
    locked,
    new_run_id,
    read_manifest,
    validate_label,
)
from ldectl.store.writer_lock import WriterLock

if TYPE_CHECKING:
    from ldectl.store.registry import Registry

logger = logging.getLogger(__name__)

_STEP_FILE_RE = re.compile(r"^step_(\d+)\.h5\Z")
_CHECKPOINT_CHOICE_RE = re.compile(r"^step_(\d{1,19})\Z")
_IMMUTABLE_KEYS = frozenset({"schema_version", "run_id", "created_at", "run_key", "spec_hash"})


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
        manifest, _ = read_manifest(path)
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
        self._manifest, _ = read_manifest(self.manifest_path)
        return self.manifest

    def spec_text(self) -> str:
        path = self.dir / "spec.yaml"
        try:
            return read_bounded(path, MAX_RUN_SPEC_BYTES).decode("utf-8")
        except (UnreadableFile, UnicodeDecodeError) as exc:
            raise CheckpointError(f"the run's spec.yaml cannot be read: {exc}", str(path), "retrain the run") from None

    def status(self) -> str:
        """The run's status as the registry shows it: a ``running`` run whose writer died is ``interrupted``."""
        return str(live_status(self._manifest, self.dir)["status"])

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
        with writing(self.manifest_path, f"update the manifest of run {self.id}"), locked(self.dir / ".manifest.lock"):
            manifest, _ = read_manifest(self.manifest_path)
            change(manifest)
            manifest["updated_at"] = iso_time(self.registry.clock())
            atomic_write_text(self.manifest_path, dump_manifest(manifest))
            stamp = file_stamp(os.stat(self.manifest_path))
        fault_point("manifest.updated", self.manifest_path)
        self._manifest = manifest
        self.registry.index.upsert(manifest, stamp)
        return self.manifest

    # -- metrics ------------------------------------------------------------

    def append_metrics(self, record: Mapping[str, Any]) -> None:
        """Append one JSON line to ``metrics.jsonl`` and flush it."""
        if not isinstance(record, Mapping):
            raise TypeError(f"a metrics record is a mapping, not a {type(record).__name__}")
        line = json.dumps(dict(record), default=json_default).encode() + b"\n"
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
            "created_at": iso_time(self.registry.clock()),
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


