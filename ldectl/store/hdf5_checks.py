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
_OUR_FILTERS = frozenset({h5py.h5z.FILTER_DEFLATE, h5py.h5z.FILTER_SHUFFLE, 32000})  # gzip, shuffle, lzf (replay segments)
MAX_COMPRESSION_RATIO = 1100
"""The most a filtered dataset may expand over the file's size: above gzip's limit of about 1032:1."""


def check_declared_size(group: h5py.Group, file_size: int, where: str, fix: str = _FIX) -> None:
    """Refuse a file whose datasets declare more data than the file's ``file_size`` bytes can hold.

    ldectl writes datasets contiguous and unfiltered, so their data is in the
    file byte for byte, except replay segments, which are gzip or lzf
    compressed: those may declare up to :data:`MAX_COMPRESSION_RATIO` times
    the file's size. A filter ldectl never writes is refused, and so is a
    file whose datasets promise more bytes than that (an unallocated dataset
    reads as fill values, so the reader would only allocate them). A variable-length string (the spec, the JSON blobs) must be
    a scalar. Call it before reading any data.
    """
    declared = 0
    filtered = 0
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
            plist = member.id.get_create_plist()
            filters = {plist.get_filter(i)[0] for i in range(plist.get_nfilters())}
            if filters - _OUR_FILTERS:
                raise CheckpointError(f"dataset {member.name} uses a filter ldectl never writes", where, fix)
            if member.dtype.kind == "O":
                if member.shape != ():
                    raise CheckpointError(f"text dataset {member.name} has shape {member.shape}, not a scalar", where,
                                          fix)
                continue
            size = int(np.prod(member.shape or (), dtype=object)) * member.dtype.itemsize
            if filters:
                filtered += size
            else:
                declared += size
            if declared > file_size or filtered > MAX_COMPRESSION_RATIO * file_size:
                raise CheckpointError(
                    f"the datasets declare more than {declared + filtered} bytes but the file holds {file_size}", where, fix
                )
