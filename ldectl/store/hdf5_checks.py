"""Checks an HDF5 file must pass before ldectl reads data from it (checkpoints, replay segments, eval records).

A crafted file can declare datasets far larger than itself: a few hundred
added bytes describe an unallocated 5·10⁸-element dataset that reads back as
2 GB of fill values. :func:`check_declared_size` bounds what the file's
datasets declare by the file's own size before anything is read.
"""

from __future__ import annotations

import h5py
import numpy as np

from ldectl.errors import CheckpointError

_FIX = "the file was not written by ldectl or is damaged; do not load it"


def check_declared_size(group: h5py.Group, file_size: int, where: str, fix: str = _FIX) -> None:
    """Refuse a file whose datasets declare more data than the file's ``file_size`` bytes can hold.

    ldectl writes every dataset contiguous and unfiltered, so its data is in
    the file byte for byte; a dataset with a filter (compression) is not
    ldectl's, and one whose shape promises more bytes than the file has (an
    unallocated dataset reads as fill values) would only make the reader
    allocate them. A variable-length string (the spec, the JSON blobs) must be
    a scalar. Call it before reading any data.
    """
    declared = 0
    stack = [group]
    while stack:
        current = stack.pop()
        for name in current:
            member = current.get(name)
            if isinstance(member, h5py.Group):
                stack.append(member)
                continue
            if not isinstance(member, h5py.Dataset):
                continue
            if member.id.get_create_plist().get_nfilters() > 0:
                raise CheckpointError(f"dataset {member.name} is compressed or filtered, which ldectl never writes", where,
                                      fix)
            if member.dtype.kind == "O":
                if member.shape != ():
                    raise CheckpointError(f"text dataset {member.name} has shape {member.shape}, not a scalar", where,
                                          fix)
                continue
            declared += int(np.prod(member.shape or (), dtype=object)) * member.dtype.itemsize
            if declared > file_size:
                raise CheckpointError(
                    f"the datasets declare more than {declared} bytes but the file holds {file_size}", where, fix
                )
