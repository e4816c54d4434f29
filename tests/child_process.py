"""Run one `ldectl` command in a forked child process, the way the fault and hostile-input tests need it.

A fork starts in milliseconds (torch and the CLI are already imported in the
test process), can be killed by a fault point or a signal without taking
pytest with it, and reports what the command cost from the kernel's own
accounting (``wait4``): CPU seconds and peak resident memory. Tests bound
those, never wall-clock time; the wall-clock ``timeout`` only stops a child
that hangs (it then fails the test as a hang, however long the machine took).
"""

from __future__ import annotations

import logging
import os
import resource
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

HANG_TIMEOUT_S = 300.0
"""A child still running after this long is killed and reported as hung (a guard, not a speed test)."""


@dataclass
class Outcome:
    """How a child ended: its exit code (None if a signal killed it), output, and what it cost."""

    code: int | None
    signal: int | None
    stdout: str
    stderr: str
    cpu_s: float
    rss_growth_mb: float
    hung: bool = False

    @property
    def error_lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]

    def one_error_line(self) -> str:
        """The single line stderr holds; fails unless it is exactly one ``Error:`` line without a traceback."""
        lines = self.error_lines
        assert len(lines) == 1 and lines[0].startswith("Error: "), self.stderr[-2000:]
        assert "Traceback" not in self.stderr
        return lines[0]


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _vm_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def start_cli(
    args: Sequence[str],
    *,
    env: dict[str, str] | None = None,
    before: Callable[[], None] | None = None,
    address_space_mb: int = 4096,
) -> tuple[int, Path, Path, float]:
    """Fork a child that runs ``ldectl ARGS`` in-process; returns (pid, stdout file, stderr file, parent RSS MB).

    In the child: stdout and stderr go to files, ``env`` is added to the
    environment, logging and warnings behave as in a fresh interpreter (no
    pytest capture), torch runs one thread, the address space may grow by at
    most ``address_space_mb`` (a guard for the shared machine), and
    ``before()`` runs first (a test's monkeypatch).
    """
    folder = Path(tempfile.mkdtemp(prefix="ldectl-child-"))
    out_path, err_path = folder / "stdout", folder / "stderr"
    parent_rss = _rss_mb()
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid != 0:
        return pid, out_path, err_path, parent_rss
    code = 1
    try:
        for fd, path in ((1, out_path), (2, err_path)):
            target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(target, fd)
            os.close(target)
        sys.stdout = open(1, "w", closefd=False, buffering=1)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False, buffering=1)  # noqa: SIM115
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        logging.root.handlers.clear()
        logging.disable(logging.NOTSET)
        warnings.resetwarnings()  # pytest records warnings; a fresh interpreter prints them to stderr

        def show(message, category, filename, lineno, file=None, line=None):  # type: ignore[no-untyped-def]
            sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

        warnings.showwarning = show
        os.environ.update(env or {})
        os.environ["OMP_NUM_THREADS"] = "1"
        limit = _vm_bytes() + address_space_mb * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        import torch

        torch.set_num_threads(1)
        if before is not None:
            before()
        from ldectl.cli.main import app

        try:
            app(list(args), prog_name="ldectl")
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def wait_cli(pid: int, out_path: Path, err_path: Path, parent_rss: float, timeout: float = HANG_TIMEOUT_S) -> Outcome:
    """Wait for a child from :func:`start_cli` (killing it as hung after ``timeout``) and collect its outcome."""
    deadline = time.monotonic() + timeout
    hung = False
    while True:
        waited, status, usage = os.wait4(pid, os.WNOHANG)
        if waited == pid:
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            hung = True
            break
        time.sleep(0.02)
    code = os.waitstatus_to_exitcode(status)
    outcome = Outcome(
        code=code if code >= 0 else None,
        signal=-code if code < 0 else None,
        stdout=out_path.read_text(errors="replace"),
        stderr=err_path.read_text(errors="replace"),
        cpu_s=usage.ru_utime + usage.ru_stime,
        rss_growth_mb=usage.ru_maxrss / 1024 - parent_rss,
        hung=hung,
    )
    for path in (out_path, err_path):
        path.unlink(missing_ok=True)
    out_path.parent.rmdir()
    return outcome


def run_cli(
    args: Sequence[str],
    *,
    env: dict[str, str] | None = None,
    before: Callable[[], None] | None = None,
    timeout: float = HANG_TIMEOUT_S,
) -> Outcome:
    """Run ``ldectl ARGS`` in a forked child and wait for it (see :func:`start_cli`)."""
    return wait_cli(*start_cli(args, env=env, before=before), timeout=timeout)
