"""Test helper: bit rot in a stored checkpoint, the kind its content hash must catch."""

from __future__ import annotations

from pathlib import Path

import h5py


def damage(path: Path) -> None:
    """Flip one byte inside the largest tensor's stored bytes."""
    tensors: list[tuple[int, int | None]] = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda _, o: tensors.append((o.size, o.id.get_offset())) if isinstance(o, h5py.Dataset) else None)
    size, offset = max(t for t in tensors if t[1] is not None)
    data = bytearray(path.read_bytes())
    data[offset + size // 2] ^= 0xFF
    path.write_bytes(bytes(data))
