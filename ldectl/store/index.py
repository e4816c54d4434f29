"""The SQLite index of a registry's runs: a derived cache, never the source of truth.

Each row mirrors one run's ``manifest.json`` plus a *stamp* of the manifest file
(mtime in ns, inode, size) taken from the same open file the row was read
from, so the registry can tell cheaply whether the index is still fresh.
Manifests are replaced by rename, so every update gives a new inode and a
new stamp even on filesystems with coarse mtimes.

The database runs in WAL mode with a busy timeout, and every write happens
inside ``BEGIN IMMEDIATE`` so concurrent writers queue instead of failing
half-way. :meth:`RunIndex.upsert` and :meth:`RunIndex.delete` swallow every
SQLite error with a logged warning (a busy index never fails a job); the
readers return ``None`` when the index cannot answer, and a corrupt file is
deleted so the next rebuild starts clean.
"""

from __future__ import annotations

import json
import logging
import sqlite3
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
_SQLITE_CORRUPT = 11
_SQLITE_NOTADB = 26

_COLUMNS = (
    "run_id",
    "name",
    "algo",
    "scenario",
    "formation",
    "seed",
    "status",
    "created_at",
    "updated_at",
    "step",
    "manifest_mtime",
    "manifest_stamp",
    "manifest",
)
_CREATE = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    name TEXT,
    algo TEXT,
    scenario TEXT,
    formation TEXT,
    seed INTEGER,
    status TEXT,
    created_at TEXT,
    updated_at TEXT,
    step INTEGER,
    manifest_mtime INTEGER NOT NULL,
    manifest_stamp TEXT NOT NULL,
    manifest TEXT NOT NULL
)
"""
_UPSERT = f"INSERT OR REPLACE INTO runs ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' for _ in _COLUMNS)})"


def is_corrupt(exc: sqlite3.Error) -> bool:
    """True for errors that mean a damaged file, not a busy or locked one."""
    code = getattr(exc, "sqlite_errorcode", None)
    if code is not None:
        return code & 0xFF in (_SQLITE_CORRUPT, _SQLITE_NOTADB)
    return type(exc) is sqlite3.DatabaseError


class RunIndex:
    """The ``index.sqlite`` cache of one registry."""

    def __init__(self, path: Path, *, busy_timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s

    # -- connection ---------------------------------------------------------

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        """A short-lived connection with the schema in place (one per call, so
        nothing is shared across forks or threads)."""
        conn = sqlite3.connect(self.path, timeout=self.busy_timeout_s, isolation_level=None)
        try:
            conn.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_s * 1000)}")
            conn.execute("PRAGMA journal_mode = WAL")
            if conn.execute("PRAGMA user_version").fetchone()[0] != SCHEMA_VERSION:
                with _immediate(conn):
                    if conn.execute("PRAGMA user_version").fetchone()[0] != SCHEMA_VERSION:
                        conn.execute("DROP TABLE IF EXISTS runs")
                        conn.execute(_CREATE)
                        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            yield conn
        finally:
            conn.close()

    def destroy(self) -> None:
        """Delete the index files (the next write recreates them)."""
        for suffix in ("", "-wal", "-shm", "-journal"):
            Path(f"{self.path}{suffix}").unlink(missing_ok=True)

    def _handle(self, exc: Exception, action: str) -> None:
        if isinstance(exc, sqlite3.Error) and is_corrupt(exc):
            logger.warning("run index %s is damaged (%s); deleting it to rebuild", self.path, exc)
            try:
                self.destroy()
            except OSError as unlink_error:
                logger.warning("cannot delete damaged run index %s: %s", self.path, unlink_error)
        else:
            logger.warning("run index %s unavailable while %s: %s", self.path, action, exc)

    # -- writes -------------------------------------------------------------

    def upsert(self, manifest: dict[str, Any], stamp: str) -> bool:
        """Insert or replace one run's row; False (with a warning) if the index is unavailable."""
        try:
            with self._connect() as conn, _immediate(conn):
                conn.execute(_UPSERT, _row(manifest, stamp))
            return True
        except (sqlite3.Error, OverflowError, ValueError, TypeError) as exc:
            self._handle(exc, f"updating run {manifest.get('run_id')}")
            return False

    def delete(self, run_id: str) -> bool:
        """Drop one run's row; False (with a warning) if the index is unavailable."""
        try:
            with self._connect() as conn, _immediate(conn):
                conn.execute("DELETE FROM runs WHERE run_id = ?", (run_id,))
            return True
        except (sqlite3.Error, OverflowError, ValueError, TypeError) as exc:
            self._handle(exc, f"removing run {run_id}")
            return False

    def rebuild(self, rows: Iterable[tuple[dict[str, Any], str]]) -> None:
        """Replace every row in one transaction. Raises ``sqlite3.Error``; a
        corrupt file is deleted and the rebuild retried once on a fresh one."""
        rows = list(rows)
        for attempt in (1, 2):
            try:
                with self._connect() as conn, _immediate(conn):
                    conn.execute("DELETE FROM runs")
                    conn.executemany(_UPSERT, [_row(m, stamp) for m, stamp in rows])
                return
            except sqlite3.Error as exc:
                if attempt == 2 or not is_corrupt(exc):
                    raise
                self._handle(exc, "rebuilding")

    # -- reads --------------------------------------------------------------

    def stamps(self) -> dict[str, str] | None:
        """``{run_id: manifest stamp}`` for every indexed run, or None if unavailable."""
        try:
            with self._connect() as conn:
                return dict(conn.execute("SELECT run_id, manifest_stamp FROM runs").fetchall())
        except sqlite3.Error as exc:
            self._handle(exc, "reading stamps")
            return None

    def manifests(self) -> list[dict[str, Any]] | None:
        """Every indexed manifest sorted by run id, or None if unavailable."""
        try:
            with self._connect() as conn:
                rows = conn.execute("SELECT manifest FROM runs ORDER BY run_id").fetchall()
            return [json.loads(text) for (text,) in rows]
        except sqlite3.Error as exc:
            self._handle(exc, "reading manifests")
            return None
        except ValueError as exc:
            logger.warning("run index %s holds unreadable JSON (%s); deleting it", self.path, exc)
            self.destroy()
            return None


@contextmanager
def _immediate(conn: sqlite3.Connection) -> Iterator[None]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        try:
            conn.execute("ROLLBACK")
        except sqlite3.Error:
            pass  # the connection is gone; closing it discards the transaction anyway
        raise
    conn.execute("COMMIT")


def _row(manifest: dict[str, Any], stamp: str) -> tuple[object, ...]:
    mtime = int(stamp.split(":", 1)[0])
    return (
        manifest["run_id"],
        manifest.get("name"),
        manifest.get("algo"),
        manifest.get("scenario"),
        manifest.get("formation"),
        manifest.get("seed"),
        manifest.get("status"),
        manifest.get("created_at"),
        manifest.get("updated_at"),
        manifest.get("step"),
        mtime,
        stamp,
        json.dumps(manifest, sort_keys=True),
    )
