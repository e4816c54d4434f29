"""Reading a file someone else may have put there: regular files only, never blocking, never unbounded.

Spec files, manifests, a run's ``spec.yaml`` and ``metrics.jsonl`` are read
through :func:`read_bounded`. A FIFO would block ``open`` or ``read`` for ever
and a character device such as ``/dev/zero`` never ends, so the file is
opened with ``O_NONBLOCK``, refused unless ``fstat`` says it is a regular file,
and read to at most ``limit`` bytes. Callers turn :class:`UnreadableFile`
into the error of their layer (a spec error, a registry error).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path


class UnreadableFile(Exception):
    """The file is missing, not a regular file, larger than allowed, or the read failed; ``reason`` says which."""

    def __init__(self, path: Path, reason: str, *, missing: bool = False) -> None:
        self.path = path
        self.reason = reason
        self.missing = missing
        super().__init__(f"{path}: {reason}")


_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def read_bounded(path: Path | str, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Raises:
        UnreadableFile: missing, not a regular file, over ``limit`` bytes, or unreadable.
    """
    return read_bounded_stat(path, limit)[0]


def read_bounded_stat(path: Path | str, limit: int) -> tuple[bytes, os.stat_result]:
    """:func:`read_bounded`, with the ``fstat`` of the very file that was read."""
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise UnreadableFile(path, "file not found", missing=True) from None
    except IsADirectoryError:
        raise UnreadableFile(path, "is a folder, not a file") from None
    except OSError as exc:
        raise UnreadableFile(path, f"cannot open: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        mode = st.st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
            raise UnreadableFile(path, f"is {kind}, not a regular file")
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > limit:
            raise UnreadableFile(path, f"larger than {limit} bytes")
        return b"".join(chunks), st
    except OSError as exc:
        raise UnreadableFile(path, f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
