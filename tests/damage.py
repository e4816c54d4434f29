"""Test helper: bit rot in a stored checkpoint, the kind its content hash must catch."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py

from ldectl.store.registry import Registry


def damage(path: Path) -> None:
    """Flip one byte inside the largest tensor's stored bytes."""
    tensors: list[tuple[int, int | None]] = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda _, o: tensors.append((o.size, o.id.get_offset())) if isinstance(o, h5py.Dataset) else None)
    size, offset = max(t for t in tensors if t[1] is not None)
    data = bytearray(path.read_bytes())
    data[offset + size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def assert_damaged_run_exits_4(invoke: Callable[..., Any], registry: str, run_id: str, resume_steps: int) -> None:
    """Damage both checkpoints of a run; `eval` and `train --resume` of it must exit 4 with a clear error."""
    run = Registry(registry).get(run_id)
    for path in {run.resolve_checkpoint("best"), run.resolve_checkpoint("last")}:
        damage(path)
    damaged = invoke("eval", run_id, "--episodes", "2", "--registry", registry)
    assert damaged.exit_code == 4 and damaged.stderr.startswith("Error: ")
    resumed = invoke("train", "--resume", run_id, "--steps", str(resume_steps), "--registry", registry)
    assert resumed.exit_code == 4 and resumed.stderr.startswith("Error: ")
