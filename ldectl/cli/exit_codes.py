"""The one table of exit codes (documented in the README)."""

from __future__ import annotations

from enum import IntEnum

from ldectl.errors import CheckpointError, LdectlError, RunNotFoundError, SpecError, UsageError


class ExitCode(IntEnum):
    OK = 0
    UNEXPECTED = 1
    USAGE = 2
    INVALID_SPEC = 3
    CHECKPOINT = 4
    RUN_NOT_FOUND = 5
    INTERRUPTED = 130


def exit_code_for(exc: LdectlError) -> ExitCode:
    if isinstance(exc, SpecError):
        return ExitCode.INVALID_SPEC
    if isinstance(exc, CheckpointError):
        return ExitCode.CHECKPOINT
    if isinstance(exc, RunNotFoundError):
        return ExitCode.RUN_NOT_FOUND
    if isinstance(exc, UsageError):
        return ExitCode.USAGE
    return ExitCode.UNEXPECTED
