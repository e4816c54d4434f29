"""How tensors are laid out in an HDF5 file: stored as they are, or chunked and compressed.

:func:`dataset_storage` turns a compression name into h5py dataset options.
Compressed tensors are cut into chunks of whole rows (first axis) of about
1 MiB, each passed through the codec. Readers need nothing special: h5py
decompresses on read, and ``gzip`` is part of every HDF5 build (``lzf`` only
of h5py's). HDF5's byte-shuffle filter is not used: on replay segments of the
default task it made files larger, not smaller (their bulk is the zeros of
padded neighbour and obstacle slots, which need no regrouping).
"""

from __future__ import annotations

from typing import Any

import numpy as np

COMPRESSIONS: tuple[str, ...] = ("none", "lzf", *(f"gzip-{level}" for level in range(1, 10)))
"""The accepted names: ``none``, ``lzf``, or ``gzip-<level>`` with level 1 (fastest) to 9 (smallest)."""

CHUNK_BYTES = 2**20


def dataset_storage(array: np.ndarray, compression: str) -> dict[str, Any]:
    """The keyword arguments of ``h5py.Group.create_dataset`` that store ``array`` with ``compression``."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r} is not one of {', '.join(COMPRESSIONS)}")
    if compression == "none" or array.ndim == 0 or array.size == 0:
        return {}  # HDF5 cannot chunk a scalar, and an empty dataset has nothing to squeeze
    codec, _, level = compression.partition("-")
    row_bytes = max(1, array.nbytes // array.shape[0])
    rows = max(1, min(array.shape[0], CHUNK_BYTES // row_bytes))
    options: dict[str, Any] = {"chunks": (rows, *array.shape[1:]), "compression": codec}
    if level:
        options["compression_opts"] = int(level)
    return options
