"""The replay buffer on disk, so an interrupted off-policy run resumes with exactly the buffer it had.

The buffer is kept beside the checkpoints as write-once segments rather than
inside each checkpoint, so a checkpoint costs the megabytes of the learner,
not the gigabytes of the buffer. Segments are written compressed (the
``training.replay_compression`` of the spec); only an unfinished run needs
them, and a finished run's are removed unless the spec keeps them
(:func:`ldectl.store.footprint.remove_replay`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ldectl.errors import CheckpointError
from ldectl.store.checkpoint import load_checkpoint, save_checkpoint
from ldectl.store.disk import writing
from ldectl.store.faults import fault_point
from ldectl.store.footprint import replay_removed_at
from ldectl.training.replay import ReplayBuffer


class ReplaySegments:
    """The replay buffer on disk: write-once segment files under ``<run>/replay/``.

    Transitions are numbered in the order they were added (global index g,
    the frame count when they were added); the ring keeps the newest ``size``
    of them, g at slot (g − base) mod capacity, where ``base`` is the frame at
    which the buffer started empty (0, or the frame a run was extended at
    after its replay had been removed). At each checkpoint the transitions
    added since the previous one are written as ``seg_<first g>.h5``
    (checkpoint format, own content hash), and the checkpoint lists the
    segments that cover the ring's window with their hashes. Resuming reads
    the listed segments, checks the hashes and puts every transition back at
    its slot, so the buffer is restored exactly. Segments that fall wholly out
    of the newest checkpoint's window are deleted.
    """

    def __init__(self, folder: Path, run_id: str, *, compression: str = "none") -> None:
        self.folder = folder
        self.run_id = run_id
        self.compression = compression
        self.segments: list[dict[str, Any]] = []  # {"name", "sha256", "start", "count"}
        self.total_added = 0
        self.base = 0

    def write(self, replay: ReplayBuffer, total_added: int) -> dict[str, Any]:
        """Write the transitions not yet on disk; returns the blob the checkpoint stores."""
        window_start = total_added - len(replay)
        written_to = self.segments[-1]["start"] + self.segments[-1]["count"] if self.segments else self.base
        first = max(written_to, window_start)
        if total_added > first:
            state = replay.state_tensors()
            slots = (torch.arange(first, total_added) - self.base) % replay.capacity
            rows = {key: value[slots.to(value.device)] for key, value in state.items() if key.startswith("data/")}
            name = f"seg_{first}.h5"
            with writing(self.folder, "create the replay folder"):
                self.folder.mkdir(parents=True, exist_ok=True)
            digest = save_checkpoint(
                self.folder / name,
                tensors=rows,
                attrs={"kind": "replay-segment", "run_id": self.run_id, "start": first, "count": total_added - first},
                spec_text="",
                compression=self.compression,
            )
            self.segments.append({"name": name, "sha256": digest, "start": first, "count": total_added - first})
            fault_point("replay.segment_sealed", self.folder / name)
        self.segments = [s for s in self.segments if s["start"] + s["count"] > window_start]
        self.total_added = total_added
        blob: dict[str, Any] = {"total_added": total_added, "segments": list(self.segments)}
        if self.base:
            blob["base"] = self.base
        return blob

    def prune(self) -> None:
        """Delete segment files no longer listed (wholly outside the newest window)."""
        keep = {s["name"] for s in self.segments}
        for path in self.folder.glob("seg_*.h5"):
            if path.name not in keep:
                path.unlink(missing_ok=True)

    def start_empty(self, total_added: int) -> None:
        """Begin an empty buffer at frame ``total_added``: every segment file on disk is deleted.

        For a run extended after its replay was removed: the transitions added
        from now on are numbered from ``total_added`` and fill the ring from slot 0.
        """
        self.segments, self.total_added, self.base = [], total_added, total_added
        for path in [*self.folder.glob("seg_*.h5"), *self.folder.glob("*.tmp")]:
            path.unlink(missing_ok=True)

    def restore(self, replay: ReplayBuffer, blob: dict[str, Any]) -> None:
        """Fill ``replay`` from the segments ``blob`` lists; stray newer segments and temp files are deleted."""
        self.segments = [dict(s) for s in blob["segments"]]
        self.total_added = int(blob["total_added"])
        self.base = int(blob.get("base", 0))
        listed = {s["name"] for s in self.segments}
        for path in self.folder.glob("seg_*.h5"):  # written after the checkpoint by a run that then crashed
            start = path.stem.split("_", 1)[1]
            if path.name not in listed and start.isdigit() and int(start) >= self.total_added:
                path.unlink(missing_ok=True)
        for path in self.folder.glob("*.tmp"):  # a segment write cut short by a crash
            path.unlink(missing_ok=True)
        size = min(self.total_added - self.base, replay.capacity)
        window_start = self.total_added - size
        parts: dict[str, list[torch.Tensor]] = {}
        for seg in self.segments:
            ckpt = load_checkpoint(self.folder / seg["name"])
            if ckpt.content_sha256 != seg["sha256"]:
                raise CheckpointError(
                    "replay segment does not match its checkpoint", str(ckpt.path), "resume from an older checkpoint"
                )
            skip = max(window_start - seg["start"], 0)
            for key, value in ckpt.tensors.items():
                parts.setdefault(key, []).append(value[skip:])
        rows = {key: torch.cat(values) for key, values in parts.items()}
        # slot s holds the transition g of the window [window_start, total_added) with g − base ≡ s (mod capacity)
        slots = torch.arange(size)
        order = (slots - (window_start - self.base)) % replay.capacity
        state = {key: value[order] for key, value in rows.items()}
        if not state:  # nothing stored yet: take the empty layout from the buffer itself
            state = {key: value for key, value in replay.state_tensors().items() if key.startswith("data/")}
        state |= {
            "position": torch.tensor((self.total_added - self.base) % replay.capacity),
            "size": torch.tensor(size),
            "capacity": torch.tensor(replay.capacity),
        }
        replay.load_state_tensors(state)


class PersistentReplay:
    """The replay's part of a replay-based loop's checkpoints (the off-policy and the value-based loop): the
    capacity it started with and a pending refill in the checkpoint's blobs, the buffer as write-once segments.

    A loop derives from this before :class:`~ldectl.training.lifecycle.TrainingLoop` and sets ``replay``,
    ``replay_capacity``, ``replay_refill`` (0) and ``segments`` (None without a run).
    """

    replay: ReplayBuffer
    replay_capacity: int
    replay_refill: int
    segments: ReplaySegments | None
    run: Any
    spec: Any
    counters: Any
    notes: list[dict[str, Any]]

    def replay_blobs(self) -> dict[str, Any]:
        """The JSON blobs a checkpoint keeps for the replay."""
        blobs: dict[str, Any] = {"replay_capacity": self.replay_capacity}
        if self.replay_refill:
            blobs["replay_refill"] = self.replay_refill
        return blobs

    def write_persistent(self) -> dict[str, Any]:
        """Write the transitions added since the last checkpoint as a segment; the blob lists the segments."""
        if self.segments is None:
            return {}
        return {"replay": self.segments.write(self.replay, self.counters.frames)}  # every frame adds one transition

    def prune_persistent(self) -> None:
        if self.segments is not None:
            self.segments.prune()

    def discard_persistent(self) -> None:
        """Delete every replay segment (a run restarted from scratch)."""
        if self.run is not None:
            for path in (self.run.dir / "replay").glob("seg_*.h5"):
                path.unlink()

    def restore_replay(self, checkpoint: Any) -> None:
        """Restore the buffer from ``checkpoint`` exactly, or, where the run's replay was removed for this checkpoint
        (a finished run keeps none unless ``training.keep_replay``), start it empty: updates then wait for
        ``replay_refill`` transitions, and ``notes`` says how the continuation differs."""
        self.replay_refill = int(checkpoint.json_blobs.get("replay_refill", 0))
        if self.segments is None or self.run is None:
            return
        frames = self.counters.frames
        removed = replay_removed_at(self.run.manifest)
        if removed is None or removed < frames:
            self.segments.restore(self.replay, checkpoint.json_blobs["replay"])
            return
        self.segments.start_empty(frames)
        t = self.spec.training
        self.replay_refill = min(self.replay.capacity, max(t.warmup_steps, self.spec.algorithm.batch_size))
        self.notes.append({
            "kind": "replay-refilled", "frames": frames, "refill": self.replay_refill,
            "message": f"run {self.run.id}: its replay was removed at frame {removed} (a finished run keeps none unless "
                       "training.keep_replay), so training goes on with an empty buffer refilled from the policy; "
                       f"updates resume once it holds {self.replay_refill} transitions. The continuation is not the "
                       "one an uninterrupted longer run would have flown.",
        })

    @classmethod
    def resume_options(cls, checkpoint: Any) -> dict[str, Any]:
        """Constructor arguments a resumed run takes from its checkpoint: the replay capacity it started with."""
        return {"replay_capacity": checkpoint.json_blobs.get("replay_capacity")}
