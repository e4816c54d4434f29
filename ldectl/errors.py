"""The exceptions the library raises for problems a user can fix.

Each carries the three parts of a CLI error line (`Error: <what>: <where>: <how to
fix>`). The CLI maps each class to an exit code (see ``ldectl.cli.exit_codes``);
library code never exits.
"""

from __future__ import annotations


class LdectlError(Exception):
    """Base class: a problem with a clear message and a place to point at."""

    def __init__(self, what: str, where: str = "", fix: str = "") -> None:
        self.what = what
        self.where = where
        self.fix = fix
        super().__init__(self.line())

    def line(self) -> str:
        parts = [p for p in (self.what, self.where, self.fix) if p]
        return ": ".join(parts)


class SpecError(LdectlError):
    """A spec file or value is invalid (exit 3)."""


class UsageError(LdectlError):
    """The command line asks for something inconsistent (exit 2)."""


class CheckpointError(LdectlError):
    """A checkpoint or the registry is damaged or unsupported (exit 4)."""


class RunNotFoundError(LdectlError):
    """A run id (or label) is not in the registry (exit 5)."""
