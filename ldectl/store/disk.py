"""What a failed write means for the user: a full, read-only or forbidden disk as one registry error.

Every write into a registry (run folders, manifests, checkpoints, replay
segments, evaluation records) runs inside :func:`writing`, which turns the
``OSError`` of a failed write into a :class:`~ldectl.errors.DiskError` (exit
4) naming the path and what to do, instead of an unexpected error (exit 1).
"""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ldectl.errors import CheckpointError, DiskError, LdectlError

_FULL = "free space on that disk (or pass another --registry), then run the command again"
_FIXES: dict[int, tuple[str, str]] = {
    errno.ENOSPC: ("no space left on the device", _FULL),
    errno.EDQUOT: ("the disk quota is exceeded", _FULL),
    errno.EROFS: ("the filesystem is read-only", "remount it read-write, or pass a writable --registry"),
    errno.EACCES: ("permission denied", "make the registry writable for this user, or pass another --registry"),
    errno.EPERM: ("operation not permitted", "make the registry writable for this user, or pass another --registry"),
}
DISK_ERRNOS = frozenset(_FIXES)
"""The errno values that mean "this disk refuses writes" rather than a bug."""


def disk_error(exc: OSError, path: Path | str | None, action: str) -> CheckpointError:
    """The registry error for ``exc`` raised while trying to ``action`` (``"write the manifest"``) at ``path``."""
    where = str(path if path is not None else exc.filename or "")
    code = exc.errno if isinstance(exc.errno, int) else None
    if code in _FIXES:
        reason, fix = _FIXES[code]
        return DiskError(f"cannot {action}: {reason}", where, fix)
    return CheckpointError(f"cannot {action}: {exc.strerror or exc}", where, "check the disk and run the command again")


@contextmanager
def writing(path: Path | str, action: str) -> Iterator[None]:
    """Run a write; an ``OSError`` leaves as the :func:`disk_error` for ``path`` (library errors pass through)."""
    try:
        yield
    except LdectlError:
        raise
    except OSError as exc:
        raise disk_error(exc, path, action) from exc
