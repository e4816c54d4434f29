"""What a run's training log means to a reader: the records kept past resume markers, from either file.

``metrics.jsonl`` is append-only, so a session that crashed after its last
checkpoint leaves records the resumed session writes again. Resuming such a
run appends a marker ``{"kind": "resume", "frames": F}`` (F: the frame of
the checkpoint it resumed from); a reader drops every record before the
marker whose ``frames`` is past F (:func:`effective_records`). The markers
themselves stay, so a reader can still see where sessions joined.

:func:`training_records` gives a run folder's records from ``metrics.jsonl``,
or from ``metrics.h5`` where the log is absent (a folder copied without it).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ldectl.store.registry import Run

RESUME_KIND = "resume"
"""The ``kind`` of the marker a resumed run appends to its log."""


def effective_records(records: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The records a reader keeps, in log order: at each resume marker, earlier records past its frame go."""
    kept: list[dict[str, Any]] = []
    for record in records:
        if record.get("kind") == RESUME_KIND:
            frames = _frames(record)
            if frames is not None:
                kept = [r for r in kept if (_frames(r) or 0) <= frames]
        kept.append(dict(record))
    return kept


def training_records(run: Run) -> list[dict[str, Any]]:
    """A run's effective records: from its ``metrics.jsonl``, else its ``metrics.h5``, else none."""
    if run.metrics_path.is_file():
        return effective_records(run.read_metrics())
    h5 = run.dir / "metrics.h5"
    if h5.is_file():
        from ldectl.store.metrics_h5 import read_records  # h5py only when there is an HDF5 file to read

        return read_records(h5)
    return []


def _frames(record: Mapping[str, Any]) -> int | None:
    value = record.get("frames")
    return value if isinstance(value, int) and not isinstance(value, bool) else None
