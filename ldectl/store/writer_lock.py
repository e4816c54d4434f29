"""One writer per run: an ``flock`` on ``<run>/.writer.lock`` held by the process that trains the run.

``train`` (new or ``--resume``) holds the lock for as long as it writes the
run; the kernel drops it when that process ends in any way, ``kill -9``
included, so the lock never goes stale. A second trainer of the same run, or
``runs rm`` while it trains, is refused with the holder's process id. A run
whose manifest still says ``running`` while nobody holds its lock was left by
a writer that died: the registry shows it as ``interrupted``.

``flock`` (not ``lockf``) because its locks belong to one open file, not the
whole process: a probe from the trainer's own process (listing runs while
training) sees the lock as held, and closing the probe's descriptor does not
release the trainer's lock. Where the filesystem has no locks (``ENOLCK``),
the run is written unlocked with a warning, as before.
"""

from __future__ import annotations

import errno
import logging
import os
from pathlib import Path
from types import TracebackType

from ldectl.bounded_read import UnreadableFile, read_bounded
from ldectl.errors import CheckpointError
from ldectl.store.disk import disk_error

try:
    import fcntl
except ImportError:  # Windows: one writer per run folder stays a rule, unenforced
    fcntl = None  # type: ignore[assignment]

logger = logging.getLogger(__name__)

LOCK_NAME = ".writer.lock"
_BUSY = (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK)


class RunBusyError(CheckpointError):
    """Another live process writes this run (exit 4)."""


def lock_path(run_dir: Path) -> Path:
    return Path(run_dir) / LOCK_NAME


def holder_pid(run_dir: Path) -> int | None:
    """The process id written into the lock file (None if unreadable)."""
    try:
        text = read_bounded(lock_path(run_dir), 64).decode("ascii", "replace").strip()
    except UnreadableFile:
        return None
    return int(text) if text.isdigit() else None


class WriterLock:
    """The exclusive writer lock of one run folder; use as a context manager or call acquire()/release()."""

    def __init__(self, run_dir: Path, run_id: str) -> None:
        self.run_dir = Path(run_dir)
        self.run_id = run_id
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> WriterLock:
        """Take the lock without waiting.

        Raises:
            RunBusyError: another process holds it.
            DiskError: the lock file cannot be created (a full or read-only registry).
        """
        path = lock_path(self.run_dir)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise disk_error(exc, self.run_dir, f"lock run {self.run_id} for writing") from exc
        if fcntl is None:
            self._fd = fd
            return self
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in _BUSY:
                os.close(fd)
                pid = holder_pid(self.run_dir)
                who = f"process {pid}" if pid else "another process"
                raise RunBusyError(
                    f"run {self.run_id} is being written by {who}", str(self.run_dir),
                    "wait for it to finish or stop it first; one process writes a run at a time",
                ) from None
            logger.warning("cannot lock %s (%s); writing run %s without the lock", path, exc, self.run_id)
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:
            pass  # the pid only improves the message others see; the lock is what counts
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> WriterLock:
        return self.acquire() if not self.held else self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()


def writer_alive(run_dir: Path) -> bool | None:
    """Whether a live process holds the run's writer lock: True, False, or None where it cannot be told."""
    if fcntl is None:
        return None
    try:
        fd = os.open(lock_path(run_dir), os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        return False  # never locked (a run of an older ldectl, or one whose creation was cut short)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        return True if exc.errno in _BUSY else None
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)
