"""The exceptions the library raises for problems a user can fix.

Each carries the three parts of a CLI error line (`Error: <what>: <where>: <how to
fix>`). The CLI maps each class to an exit code (see ``ldectl.cli.exit_codes``);
library code never exits.
"""

from __future__ import annotations

import re
import reprlib

MAX_PART_CHARS = 600
"""Each part of an error line is cut to this many characters (ours): an error names its input, it never echoes it."""

_CONTROL = re.compile(r"[\x00-\x1f\x7f]+")
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict, _REPR.maxset = 3, 6, 6, 6, 6
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 60, 60, 40


def one_line(text: object, limit: int = MAX_PART_CHARS) -> str:
    """``text`` as one line (control characters, newlines included, become a space), cut to ``limit`` characters."""
    flat = _CONTROL.sub(" ", str(text)).strip()
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def clip_repr(value: object, limit: int = 60) -> str:
    """A short ``repr`` of ``value`` for an error message; never builds the whole repr of a large input."""
    try:
        text = _REPR.repr(value)
    except (ValueError, RecursionError):  # an int too long to print (Python refuses > 4300 digits)
        text = f"<{type(value).__name__} too large to show>"
    return one_line(text, limit)


class LdectlError(Exception):
    """Base class: a problem with a clear message and a place to point at."""

    def __init__(self, what: str, where: str = "", fix: str = "") -> None:
        self.what = what
        self.where = where
        self.fix = fix
        super().__init__(self.line())

    def line(self) -> str:
        """The error as one line: every part flattened and cut (see :func:`one_line`)."""
        parts = [one_line(p) for p in (self.what, self.where, self.fix) if p]
        return ": ".join(parts)


class SpecError(LdectlError):
    """A spec file or value is invalid (exit 3)."""


class UsageError(LdectlError):
    """The command line asks for something inconsistent (exit 2)."""


class CheckpointError(LdectlError):
    """A checkpoint or the registry is damaged or unsupported (exit 4)."""


class DiskError(CheckpointError):
    """A write into the registry failed: the disk is full or read-only, or permission is denied (exit 4)."""


class RunNotFoundError(LdectlError):
    """A run id (or label) is not in the registry (exit 5)."""
