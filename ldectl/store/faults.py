"""Named fault points: where the fault-injection tests break a write on purpose.

The code that writes a registry calls :func:`fault_point` at the moments a
crash or a failing disk matters (the folder exists but holds no manifest, a
checkpoint's temporary file is complete but not renamed, ...). Nothing
happens unless the environment variable ``LDECTL_FAULT`` names the point, so
a normal run pays one dictionary lookup per call::

    LDECTL_FAULT="checkpoint.temp_written=kill"          # SIGKILL at the first hit
    LDECTL_FAULT="manifest.updated@3=kill"               # ... at the third hit
    LDECTL_FAULT="checkpoint.temp_written=enospc,eval.written=erofs"

Actions: ``kill`` (the process dies by SIGKILL, as with ``kill -9``),
``enospc`` and ``erofs`` (the write raises the OSError a full or read-only
disk gives), ``stall`` (sleep, after touching the file ``LDECTL_FAULT_NOTIFY``
names, until a signal or the test ends it), ``fill`` (fill the filesystem
holding the point's path until it is really full; refused on a filesystem
larger than :data:`FILL_MAX_BYTES`, so it only ever fills a small test disk).
"""

from __future__ import annotations

import errno
import os
import signal
import time
from pathlib import Path

FAULT_ENV = "LDECTL_FAULT"
NOTIFY_ENV = "LDECTL_FAULT_NOTIFY"
FILL_MAX_BYTES = 256 * 2**20

FAULT_POINTS: dict[str, str] = {
    "run.folder_created": "a new run's folder exists, with no spec and no manifest yet",
    "run.created": "a new run's spec and first manifest are written",
    "manifest.updated": "a manifest was replaced (before the index row follows)",
    "checkpoint.temp_written": "a checkpoint's temporary file is complete and fsynced, not yet renamed",
    "checkpoint.renamed": "a checkpoint file is in place, not yet recorded in the manifest",
    "checkpoint.recorded": "the manifest points at a new checkpoint, older files not yet pruned",
    "replay.segment_sealed": "a replay segment is in place, the checkpoint that lists it not yet written",
    "eval.written": "an evaluation's records file is in place, not yet listed in the manifest",
}
"""Every fault point, with the state the registry is in when it fires."""

ACTIONS = ("kill", "enospc", "erofs", "stall", "fill")

_hits: dict[str, int] = {}


def _plan() -> dict[str, tuple[int, str]]:
    plan: dict[str, tuple[int, str]] = {}
    for item in os.environ.get(FAULT_ENV, "").split(","):
        point, _, action = item.strip().partition("=")
        name, _, nth = point.partition("@")
        if name:
            plan[name] = (int(nth) if nth.isdigit() else 1, action or "kill")
    return plan


def fault_point(name: str, path: Path | str | None = None) -> None:
    """Inject the fault ``LDECTL_FAULT`` asks for at point ``name`` (a key of :data:`FAULT_POINTS`), if any.

    ``path`` is the file or folder being written: the OSError of ``enospc`` and
    ``erofs`` names it, and ``fill`` fills the filesystem it lives on.
    """
    if FAULT_ENV not in os.environ:
        return
    if name not in FAULT_POINTS:
        raise ValueError(f"unknown fault point {name!r}")
    planned = _plan().get(name)
    if planned is None:
        return
    _hits[name] = _hits.get(name, 0) + 1
    nth, action = planned
    if _hits[name] != nth:
        return
    where = str(path) if path is not None else name
    if action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(60)  # the signal is delivered at once; never carry on past the point
    elif action == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), where)
    elif action == "erofs":
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), where)
    elif action == "stall":
        notify = os.environ.get(NOTIFY_ENV)
        if notify:
            Path(notify).write_text(name)
        time.sleep(600)
    elif action == "fill":
        _fill(Path(where))
    else:
        raise ValueError(f"unknown fault action {action!r} for {name}; use one of {', '.join(ACTIONS)}")


def _fill(path: Path) -> None:
    """Write a filler file beside ``path`` until the filesystem refuses (ENOSPC)."""
    folder = path if path.is_dir() else path.parent
    fs = os.statvfs(folder)
    if fs.f_blocks * fs.f_frsize > FILL_MAX_BYTES:
        raise RuntimeError(f"refusing to fill {folder}: its filesystem is larger than {FILL_MAX_BYTES} bytes")
    block = b"\0" * 65536
    with open(folder / ".fault-fill", "ab", buffering=0) as f:
        try:
            while True:
                f.write(block)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
        try:
            while True:  # the last, partly free block
                f.write(b"\0" * 512)
        except OSError:
            pass
