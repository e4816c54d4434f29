"""Checking spec files of any kind: what `ldectl validate` runs for each path.

A file's kind (scenario, formation, experiment, sweep) is read from its
content. An experiment is also resolved: the scenario and formation it names
are loaded (relative paths from the experiment's folder first) and checked as
a pair, so a file that validates is one `ldectl train --config` can start
from. A sweep is expanded into its cells, each resolved the same way, so a
sweep that validates is one `ldectl sweep run` can start.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ldectl.errors import SpecError
from ldectl.specs.cells import expand
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.loading import SpecKind, build, detect_kind, read_yaml
from ldectl.specs.resolve import inline_specs
from ldectl.specs.sweep import SweepSpec
from ldectl.specs.tune import TuneSpec, check_tune_space

YAML_SUFFIXES = (".yaml", ".yml")


@dataclass
class FileCheck:
    """The outcome for one file: its kind when it could be told, and the error line when it failed."""

    path: str
    kind: SpecKind | None
    ok: bool
    error: str | None = None
    exception: SpecError | None = field(default=None, repr=False, compare=False)

    def as_json(self) -> dict[str, Any]:
        return {"path": self.path, "kind": self.kind, "ok": self.ok, "error": self.error}


def validate_file(path: Path) -> FileCheck:
    """Load, validate and (for experiments) resolve one spec file; never raises for a bad file."""
    kind: SpecKind | None = None
    try:
        data = read_yaml(path)
        kind = detect_kind(data, str(path))
        spec = build(data, kind, str(path))
        if isinstance(spec, ExperimentSpec):  # resolved as `train --config` does: the pair and the batch sizes
            inline_specs(spec, base_dir=path.parent, where=str(path))
        elif isinstance(spec, SweepSpec):
            expand(spec, path.parent, str(path))
        elif isinstance(spec, TuneSpec):
            check_tune_space(spec, path)
    except SpecError as exc:
        return FileCheck(str(path), kind, False, exc.line(), exc)
    return FileCheck(str(path), kind, True)


def yaml_files(folder: Path) -> list[Path]:
    """The YAML files directly in ``folder``, sorted."""
    return sorted(p for p in folder.iterdir() if p.suffix in YAML_SUFFIXES and p.is_file())


def validate_paths(paths: Iterable[Path]) -> list[FileCheck]:
    """One :class:`FileCheck` per file, in order; a folder stands for the YAML files directly in it."""
    checks: list[FileCheck] = []
    for path in paths:
        if not path.is_dir():
            checks.append(validate_file(path))
        elif files := yaml_files(path):
            checks.extend(validate_file(f) for f in files)
        else:
            error = SpecError(str(path), "no YAML files in this folder", "give spec files, or a folder that holds some")
            checks.append(FileCheck(str(path), None, False, error.line(), error))
    return checks
