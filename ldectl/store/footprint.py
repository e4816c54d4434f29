"""What a registry costs on disk, and the garbage collection that keeps it affordable.

:func:`run_usage` and :func:`registry_usage` measure run folders by part
(:data:`PARTS`): ``replay/`` segments, ``checkpoints/``, ``evals/``, the
metrics files (``metrics.jsonl``, ``metrics.h5``) and everything else
(manifest, spec, lock and temp files). Sizes are apparent file sizes in
bytes (``st_size``), the same on every filesystem.

:func:`plan_gc` lists what a collection may delete, run by run;
:func:`apply_gc` deletes the files of such a plan that a plan made at that
moment would list too (never a file the plan does not hold);
:func:`collect_garbage` does both, or only the first for a dry run. What a
plan holds:

* the replay segments of a *finished* run (unless its spec sets
  ``training.keep_replay``, or ``kept_replay`` asks for those too); an
  unfinished run keeps its replay, which its exact resume needs;
* replay segments no checkpoint can list (they start at or after the
  ``last`` checkpoint's frame: written by a session that crashed before its
  checkpoint), and temp files a crash left in ``replay/`` and ``checkpoints/``;
* checkpoint files other than ``last``, ``best`` and the newest
  ``keep_checkpoints`` (the run's spec value unless given), and step files
  past ``last`` that were never recorded.

A run being trained is never touched: its manifest says ``running``, or
another process holds one of the lock files in its folder. Removing a run's
replay first records ``replay_removed`` in its manifest (the frame of the
checkpoint the replay belonged to, who removed it and how many bytes), then
deletes the files, so a resumed run knows to start with an empty buffer
(:meth:`ldectl.training.offpolicy.OffPolicyTrainer.load_loop_state`).
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ldectl.store.registry import Registry, Run
from ldectl.store.writer_lock import writer_alive

logger = logging.getLogger(__name__)

PARTS = ("replay", "checkpoints", "evals", "metrics", "other")
"""The parts of a run folder :func:`run_usage` measures."""

_PART_OF_ENTRY = {"replay": "replay", "checkpoints": "checkpoints", "evals": "evals",
                  "metrics.jsonl": "metrics", "metrics.h5": "metrics"}
_SEGMENT_RE = re.compile(r"^seg_(\d+)\.h5$")
_STEP_RE = re.compile(r"^step_(\d+)\.h5$")


# ---------------------------------------------------------------------------
# disk use


def run_usage(run_dir: Path) -> dict[str, int]:
    """Bytes of each part of a run folder (:data:`PARTS`) and their ``total``."""
    usage = dict.fromkeys(PARTS, 0)
    try:
        entries = list(os.scandir(run_dir))
    except OSError:
        entries = []
    for entry in entries:
        usage[_PART_OF_ENTRY.get(entry.name, "other")] += _tree_bytes(Path(entry.path))
    usage["total"] = sum(usage[part] for part in PARTS)
    return usage


def registry_usage(registry: Registry, refs: Sequence[str] = ()) -> dict[str, Any]:
    """Disk use of each run (all of them, or those ``refs`` name) and of the registry.

    Returns ``{"runs": [{"run_id", "name", "status", "bytes": {part: n, "total": n}}],
    "runs_total": {part: n, "total": n}, "registry_bytes": n}``; ``registry_bytes``
    counts the whole registry folder (index, stray folders and all).
    """
    manifests = [registry.get(ref).manifest for ref in refs] if refs else registry.list_runs()
    rows, totals = [], dict.fromkeys((*PARTS, "total"), 0)
    for manifest in manifests:
        usage = run_usage(registry.runs_dir / manifest["run_id"])
        for key, value in usage.items():
            totals[key] += value
        rows.append({"run_id": manifest["run_id"], "name": manifest.get("name"), "status": manifest.get("status"),
                     "bytes": usage})
    return {"runs": rows, "runs_total": totals, "registry_bytes": _tree_bytes(registry.root)}


def _tree_bytes(path: Path) -> int:
    """Apparent size of a file, or of every file under a folder (links are not followed)."""
    try:
        if not path.is_dir() or path.is_symlink():
            return path.lstat().st_size
    except OSError:
        return 0
    total = 0
    for folder, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(folder, name)).st_size
            except OSError:
                continue  # deleted while we looked
    return total


# ---------------------------------------------------------------------------
# replay removal


def replay_files(run_dir: Path) -> list[Path]:
    """Every file in a run's ``replay/`` folder (segments and temp files), sorted."""
    folder = run_dir / "replay"
    return sorted(p for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []


def replay_removed_at(manifest: dict[str, Any]) -> int | None:
    """The frame up to which the run's replay was removed (its ``replay_removed`` record), or None."""
    record = manifest.get("replay_removed")
    frames = record.get("frames") if isinstance(record, dict) else None
    return frames if isinstance(frames, int) and not isinstance(frames, bool) else None


def remove_replay(run: Run, *, by: str) -> int:
    """Record in the manifest that the run's replay is removed, then delete it; returns the bytes freed.

    ``by`` says who removed it (``"finish"``, ``"gc"``). Nothing is recorded
    when the folder holds no file. A kill between the record and the last
    deletion leaves files that :func:`plan_gc` lists; the record alone is
    what a resumed run acts on.
    """
    files = replay_files(run.dir)
    if not files:
        return 0
    freed = sum(_tree_bytes(p) for p in files)
    run.update_manifest(replay_removed={"frames": _last_step(run.refresh()), "by": by, "bytes": freed})
    for path in files:
        path.unlink(missing_ok=True)
    _remove_empty_folder(run.dir / "replay")
    return freed


def _remove_empty_folder(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass  # not empty (a writer came back) or already gone


# ---------------------------------------------------------------------------
# garbage collection


@dataclass(frozen=True)
class Removal:
    """One file a collection deletes: where, what kind, how big, and why."""

    run_id: str
    path: str  # relative to the run folder
    kind: str  # "replay" (a finished run's), "checkpoint" (pruned) or "stray" (no checkpoint refers to it)
    bytes: int
    reason: str


@dataclass
class GcPlan:
    """What :func:`plan_gc` found: the files to delete, and the runs it left alone with the reason."""

    removals: list[Removal] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)

    @property
    def bytes(self) -> int:
        return sum(r.bytes for r in self.removals)

    def to_json(self) -> dict[str, Any]:
        return {"removals": [asdict(r) for r in self.removals], "skipped": list(self.skipped), "bytes": self.bytes}


def plan_gc(registry: Registry, *, keep_checkpoints: int | None = None, kept_replay: bool = False) -> GcPlan:
    """List what a collection of ``registry`` would delete (nothing is deleted here)."""
    if keep_checkpoints is not None and keep_checkpoints < 1:
        raise ValueError(f"keep_checkpoints {keep_checkpoints} must be at least 1")
    plan = GcPlan()
    for manifest in registry.list_runs():
        run_id = manifest["run_id"]
        busy = _busy(registry.runs_dir / run_id, manifest)
        if busy:
            plan.skipped.append({"run_id": run_id, "reason": busy})
            continue
        plan.removals += _run_removals(registry.runs_dir / run_id, manifest, keep_checkpoints, kept_replay)
    return plan


def collect_garbage(
    registry: Registry, *, dry_run: bool = False, keep_checkpoints: int | None = None, kept_replay: bool = False
) -> GcPlan:
    """Plan a collection (:func:`plan_gc`) and, unless ``dry_run``, apply it; returns what was (or would be) removed."""
    plan = plan_gc(registry, keep_checkpoints=keep_checkpoints, kept_replay=kept_replay)
    if dry_run:
        return plan
    done = apply_gc(registry, plan, keep_checkpoints=keep_checkpoints, kept_replay=kept_replay)
    done.skipped = [*plan.skipped, *done.skipped]
    return done


def apply_gc(
    registry: Registry, plan: GcPlan, *, keep_checkpoints: int | None = None, kept_replay: bool = False
) -> GcPlan:
    """Delete the files ``plan`` lists that are still safe to delete; returns what was deleted.

    Pass the options the plan was made with. Each run is looked at again
    just before: a file goes only if the plan lists it *and* a plan made now
    would list it too (a run that started training since, or whose newest
    checkpoint moved on, keeps what it needs). A finished run's replay removal
    is recorded in its manifest before its files go.
    """
    done = GcPlan()
    planned: dict[str, set[tuple[str, str]]] = {}
    for removal in plan.removals:
        planned.setdefault(removal.run_id, set()).add((removal.path, removal.kind))
    for run_id, paths in planned.items():
        try:
            run = registry.get(run_id)
            manifest = run.refresh()
        except Exception as exc:  # removed or damaged meanwhile: leave it
            done.skipped.append({"run_id": run_id, "reason": f"cannot read it now: {exc}"})
            continue
        busy = _busy(run.dir, manifest)
        if busy:
            done.skipped.append({"run_id": run_id, "reason": busy})
            continue
        removals = [r for r in _run_removals(run.dir, manifest, keep_checkpoints, kept_replay) if (r.path, r.kind) in paths]
        replay = [r for r in removals if r.kind == "replay"]
        if replay:  # record first: a kill mid-deletion must not leave a run that claims its replay
            run.update_manifest(replay_removed={"frames": _last_step(manifest), "by": "gc",
                                                "bytes": sum(r.bytes for r in replay)})
        for removal in removals:
            try:
                (run.dir / removal.path).unlink()
            except FileNotFoundError:
                continue  # gone already: not freed by us
            done.removals.append(removal)
        if replay:
            _remove_empty_folder(run.dir / "replay")
    return done


def _run_removals(
    run_dir: Path, manifest: dict[str, Any], keep_checkpoints: int | None, kept_replay: bool
) -> list[Removal]:
    run_id = manifest["run_id"]
    training = _training_settings(run_dir)
    last = _last_step(manifest)
    removals = []

    def add(path: Path, kind: str, reason: str) -> None:
        removals.append(Removal(run_id, path.relative_to(run_dir).as_posix(), kind, _tree_bytes(path), reason))

    # replay
    finished = manifest.get("status") == "finished"
    keep_replay = training.get("keep_replay") is True and not kept_replay
    for path in replay_files(run_dir):
        match = _SEGMENT_RE.match(path.name)
        if match is None:
            add(path, "stray", "left in replay/ by an interrupted write")
        elif finished and not keep_replay:
            add(path, "replay", "the run is finished; only an unfinished run resumes from its replay")
        elif int(match.group(1)) >= last:
            add(path, "stray", f"written after the last checkpoint (frame {last}); no checkpoint lists it")

    # checkpoints
    keep = keep_checkpoints if keep_checkpoints is not None else training.get("keep_checkpoints")
    pointers = manifest.get("checkpoints") or {}
    protected = {Path(p).name for p in (pointers.get("last"), pointers.get("best")) if p}
    steps = []
    folder = run_dir / "checkpoints"
    for path in sorted(folder.iterdir()) if folder.is_dir() else []:
        match = _STEP_RE.match(path.name)
        if match is None:
            if path.name.endswith(".tmp"):
                add(path, "stray", "left in checkpoints/ by an interrupted write")
        elif int(match.group(1)) > last:
            add(path, "stray", f"never recorded: past the last checkpoint (frame {last})")
        else:
            steps.append((int(match.group(1)), path))
    if isinstance(keep, int) and not isinstance(keep, bool) and keep >= 1:
        newest = {path.name for _, path in sorted(steps)[-keep:]}
        for _, path in sorted(steps):
            if path.name not in protected | newest:
                add(path, "checkpoint", f"older than the newest {keep} checkpoints and not `best`")
    return removals


def _training_settings(run_dir: Path) -> dict[str, Any]:
    """The ``training`` section of a run's stored spec ({} when it cannot be read)."""
    try:
        spec = yaml.safe_load((run_dir / "spec.yaml").read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        logger.warning("run %s: cannot read its spec.yaml (%s); keeping its replay and checkpoints", run_dir.name, exc)
        return {"keep_replay": True}
    training = spec.get("training") if isinstance(spec, dict) else None
    return training if isinstance(training, dict) else {}


def _last_step(manifest: dict[str, Any]) -> int:
    """The frame of the run's ``last`` checkpoint (0 without one)."""
    last = (manifest.get("checkpoints") or {}).get("last")
    match = _STEP_RE.match(Path(last).name) if isinstance(last, str) else None
    return int(match.group(1)) if match else 0


def _busy(run_dir: Path, manifest: dict[str, Any]) -> str | None:
    """Why a run must not be touched now (being trained), or None.

    A run whose manifest says ``running`` is busy unless its writer lock is
    free (its trainer died: the run is interrupted, and may be collected).
    """
    if manifest.get("status") == "running" and writer_alive(run_dir) is not False:
        return "running (a live process holds its writer lock)"
    held = _held_locks(run_dir.glob("*.lock"))
    if held:
        return f"another process holds {', '.join(p.name for p in held)}"
    return None


def _held_locks(paths: Iterable[Path]) -> list[Path]:
    """The lock files another process holds (POSIX record locks, as the registry takes them).

    Both kinds are probed: POSIX record locks (the manifest's) and whole-file
    ``flock`` locks (the writer's and a sweep worker's). A record lock this very
    process holds does not count (they belong to processes); call this from a
    process that trains nothing.
    """
    try:
        import fcntl
    except ImportError:  # no POSIX locks: the manifest status is all there is
        return []
    held = []
    for path in sorted(paths):
        try:
            with open(path, "a") as f:
                for take, drop in ((fcntl.lockf, fcntl.lockf), (fcntl.flock, fcntl.flock)):  # record and whole-file locks
                    try:
                        take(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except (BlockingIOError, PermissionError):
                        held.append(path)
                        break
                    drop(f, fcntl.LOCK_UN)
        except OSError as exc:  # e.g. ENOLCK on a network filesystem without lockd: cannot tell
            logger.debug("cannot probe lock %s: %s", path, exc)
    return held
