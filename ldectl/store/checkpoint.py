"""HDF5 checkpoints: the one file format that holds a run's restorable state.

This module owns the on-disk layout of a checkpoint, writing it atomically
and verifying it on load; :mod:`ldectl.store.state_tensors` turns torch state
(module state dicts, optimiser state, RNG state) into the named tensors it
holds and back, without pickle.

Layout (``format_version`` 1.x)::

    /                     attrs: format, format_version, ldectl_version,
                                 content_sha256, plus the caller's (run_id, step, ...)
    /tensors/<key>        one dataset per tensor; a '/' in a key nests groups
    /json/<name>          one UTF-8 string dataset per JSON blob
    /spec                 UTF-8 string dataset: the resolved experiment spec

``content_sha256`` covers every root attribute except itself, every tensor's
key, dtype, shape and bytes (sorted by key), the spec text and the JSON blobs,
with each field length-prefixed so that no two contents share a byte stream.
Loading recomputes it, so any flipped bit in the data is caught.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

import ldectl
from ldectl.errors import CheckpointError
from ldectl.store.compression import dataset_storage
from ldectl.store.disk import writing
from ldectl.store.durable import fsync_dir, fsync_file
from ldectl.store.faults import fault_point
from ldectl.store.hdf5_checks import check_declared_size
from ldectl.store.state_tensors import FIX_DAMAGED, NAME_PART

FORMAT_NAME = "ldectl.checkpoint"
FORMAT_VERSION = "1.0"
TRAINING_CHECKPOINT = "training"  # the ``kind`` attribute of a run's checkpoints (the ones that hold a policy)

AttrValue = str | int | float | bool
_RESERVED_ATTRS = frozenset({"format", "format_version", "ldectl_version", "content_sha256"})
_BLOB_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,128}\Z")
_VERSION = re.compile(r"^(\d+)\.(\d+)\Z")
_TENSOR_KINDS = frozenset("biufc")  # bool, signed, unsigned, float, complex
_HASH_DOMAIN = b"ldectl.checkpoint.content/1"

_WRITING = {TRAINING_CHECKPOINT: "a checkpoint", "replay-segment": "a replay segment"}


@dataclass
class Checkpoint:
    """A verified checkpoint in memory."""

    path: Path
    tensors: dict[str, torch.Tensor]
    attrs: dict[str, AttrValue]
    spec_text: str
    json_blobs: dict[str, object] = field(default_factory=dict)

    @property
    def content_sha256(self) -> str:
        return str(self.attrs["content_sha256"])


# ---------------------------------------------------------------------------
# save


def save_checkpoint(
    path: Path,
    *,
    tensors: Mapping[str, torch.Tensor | np.ndarray],
    attrs: Mapping[str, AttrValue],
    spec_text: str,
    json_blobs: Mapping[str, object] | None = None,
    overwrite: bool = False,
    compression: str = "none",
) -> str:
    """Write a checkpoint atomically and return its ``content_sha256``.

    The file is written to a temporary file of a unique name beside the target
    (``.<name>.<pid>-<random>.tmp``), fsynced and then renamed over ``path``,
    so a reader sees either no file or a whole one, and two writers never
    share a temporary file. A failed write (a full or read-only disk) leaves
    nothing behind and raises :class:`~ldectl.errors.DiskError`.
    Checkpoints are write-once: an existing ``path`` is refused unless
    ``overwrite`` is true. Tensors are copied to CPU; their dtype and shape
    round-trip exactly (bfloat16 is not supported). ``compression`` is one of
    :data:`~ldectl.store.compression.COMPRESSIONS`; the content hash does not depend on it.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise CheckpointError(
            "checkpoint already exists (checkpoints are write-once)",
            str(path),
            "write the checkpoint for a new step, or delete the old file first",
        )
    arrays = {key: _to_array(key, value) for key, value in tensors.items()}
    _check_keys(arrays)
    root_attrs = _root_attrs(attrs)
    if "\x00" in spec_text:
        raise ValueError("spec_text contains a NUL character, which HDF5 strings cannot hold")
    blob_texts = _blob_texts(json_blobs or {})
    digest = _content_digest(root_attrs, arrays, spec_text, blob_texts)
    root_attrs["content_sha256"] = digest

    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    training = attrs.get("kind") == TRAINING_CHECKPOINT  # the fault points name a run's checkpoints
    try:
        with writing(path, f"write {_WRITING.get(str(attrs.get('kind')), 'a checkpoint file')}"):
            path.parent.mkdir(parents=True, exist_ok=True)
            _write_file(tmp, root_attrs, arrays, spec_text, blob_texts, compression)
            fsync_file(tmp)
            if training:
                fault_point("checkpoint.temp_written", tmp)
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    if training:
        fault_point("checkpoint.renamed", path)
    return digest


def _write_file(
    tmp: Path, root_attrs: Mapping[str, AttrValue], arrays: Mapping[str, np.ndarray], spec_text: str,
    blob_texts: Mapping[str, str], compression: str = "none",
) -> None:
    """Write the checkpoint layout into the new file ``tmp``."""
    with _open_h5(tmp, "w") as f:
        for name, value in root_attrs.items():
            f.attrs[name] = value
        tensor_group = f.create_group("tensors")
        for key in sorted(arrays):
            tensor_group.create_dataset(key, data=arrays[key], **dataset_storage(arrays[key], compression))
        text_dtype = h5py.string_dtype("utf-8")
        f.create_dataset("spec", data=spec_text, dtype=text_dtype)
        blob_group = f.create_group("json")
        for name in sorted(blob_texts):
            blob_group.create_dataset(name, data=blob_texts[name], dtype=text_dtype)
        f.flush()


def _to_array(key: str, value: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        if tensor.dtype == torch.bfloat16:
            raise TypeError(f"tensor {key!r} is bfloat16, which checkpoints do not store")
        array = tensor.numpy()
    elif isinstance(value, np.ndarray):
        array = value
    else:
        raise TypeError(f"tensor {key!r} is a {type(value).__name__}, not a torch.Tensor or ndarray")
    if array.dtype.kind not in _TENSOR_KINDS:
        raise TypeError(f"tensor {key!r} has dtype {array.dtype}, which checkpoints do not store")
    # Little-endian, C-ordered bytes make the content hash machine-independent.
    return np.ascontiguousarray(array.astype(array.dtype.newbyteorder("<"), copy=False)).reshape(array.shape)


def _check_keys(arrays: Mapping[str, np.ndarray]) -> None:
    for key in arrays:
        parts = key.split("/")
        bad = [p for p in parts if p in ("", ".", "..") or not NAME_PART.match(p)]
        if bad:
            raise ValueError(f"tensor key {key!r} has an invalid part {bad[0]!r}")
        for depth in range(1, len(parts)):
            prefix = "/".join(parts[:depth])
            if prefix in arrays:
                raise ValueError(f"tensor key {key!r} nests under tensor key {prefix!r}")


def _root_attrs(attrs: Mapping[str, AttrValue]) -> dict[str, AttrValue]:
    root: dict[str, AttrValue] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "ldectl_version": ldectl.__version__,
    }
    for name, value in attrs.items():
        if name in _RESERVED_ATTRS:
            raise ValueError(f"attribute {name!r} is reserved for the checkpoint format")
        if not isinstance(value, str | int | float | bool):
            raise TypeError(f"attribute {name!r} is a {type(value).__name__}, not str/int/float/bool")
        if isinstance(value, int) and not isinstance(value, bool) and not -(2**63) <= value < 2**63:
            raise ValueError(f"attribute {name!r} = {value} does not fit in 64 bits")
        root[name] = value
    return root


def _blob_texts(json_blobs: Mapping[str, object]) -> dict[str, str]:
    texts = {}
    for name, blob in json_blobs.items():
        if not _BLOB_NAME.match(name):
            raise ValueError(f"JSON blob name {name!r} must match {_BLOB_NAME.pattern}")
        texts[name] = json.dumps(blob, sort_keys=True, separators=(",", ":"))
    return texts


# ---------------------------------------------------------------------------
# content hash


def _content_digest(
    attrs: Mapping[str, AttrValue],
    arrays: Mapping[str, np.ndarray],
    spec_text: str,
    blob_texts: Mapping[str, str],
) -> str:
    h = hashlib.sha256()

    def put(tag: bytes, payload: bytes | memoryview | np.ndarray, size: int | None = None) -> None:
        h.update(tag)
        h.update((len(payload) if size is None else size).to_bytes(8, "little"))
        h.update(payload)

    put(b"F", _HASH_DOMAIN)
    for name in sorted(attrs):
        if name == "content_sha256":
            continue
        put(b"A", name.encode())
        put(b"V", json.dumps(attrs[name]).encode())
    for key in sorted(arrays):
        array = arrays[key]
        put(b"N", key.encode())
        put(b"D", array.dtype.str.encode())
        put(b"S", json.dumps(list(array.shape)).encode())
        put(b"B", array.reshape(-1).view(np.uint8), array.nbytes)
    put(b"T", spec_text.encode())
    for name in sorted(blob_texts):
        put(b"J", name.encode())
        put(b"V", blob_texts[name].encode())
    return h.hexdigest()


# ---------------------------------------------------------------------------
# load


def load_checkpoint(path: Path, *, device: str | torch.device = "cpu") -> Checkpoint:
    """Read and verify a checkpoint; every refusal is a :class:`CheckpointError`.

    Refused: a missing or non-HDF5 or truncated file, a foreign ``format``, a
    newer major ``format_version``, any external link, soft link, external or
    virtual dataset storage (a checkpoint must never read other files),
    datasets that declare more bytes than the file holds or that are filtered
    (see :func:`check_declared_size`: checked before any data is read, so a
    few crafted bytes cannot make the reader allocate gigabytes), and a
    content hash that does not match the data.
    """
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise CheckpointError("checkpoint not found", where, "list the run's checkpoints with `ldectl runs show RUN_ID`")
    try:
        f = _open_h5(path, "r")
    except OSError as exc:
        kind = "is not an HDF5 file" if not _looks_like_hdf5(path) else "cannot be read (truncated?)"
        raise CheckpointError(f"checkpoint {kind}: {_short(exc)}", where, FIX_DAMAGED) from exc
    try:
        with f:
            raw_attrs = dict(f.attrs.items())
            _check_format({k: raw_attrs[k] for k in ("format", "format_version") if k in raw_attrs}, where)
            attrs = {name: _attr_value(value) for name, value in raw_attrs.items()}
            _refuse_foreign_storage(f, where)
            check_declared_size(f, path.stat().st_size, where, FIX_DAMAGED)
            arrays = {key: _read_array(ds) for key, ds in _datasets(f, "tensors")}
            spec_text = _read_text(f, "spec")
            blob_texts = {name: _read_text(f["json"], name) for name in _member_names(f, "json")}
    except CheckpointError:
        raise
    except Exception as exc:  # h5py raises many types for damaged files; none may escape raw
        raise CheckpointError(f"checkpoint is damaged: {_short(exc)}", where, FIX_DAMAGED) from exc

    expected = attrs.get("content_sha256")
    actual = _content_digest(attrs, arrays, spec_text, blob_texts)
    if expected != actual:
        raise CheckpointError("checkpoint is damaged: content hash mismatch", where, FIX_DAMAGED)
    try:
        json_blobs = {name: json.loads(text) for name, text in blob_texts.items()}
    except ValueError as exc:
        raise CheckpointError(f"checkpoint is damaged: {exc}", where, FIX_DAMAGED) from exc
    tensors = {
        key: torch.from_numpy(array.astype(array.dtype.newbyteorder("="), copy=False)).to(device) for key, array in arrays.items()
    }
    return Checkpoint(path=path, tensors=tensors, attrs=attrs, spec_text=spec_text, json_blobs=json_blobs)


def _check_format(raw_attrs: Mapping[str, object], where: str) -> None:
    attrs = {k: v.decode(errors="replace") if isinstance(v, bytes) else v for k, v in raw_attrs.items()}
    if attrs.get("format") != FORMAT_NAME:
        raise CheckpointError(
            f"not an ldectl checkpoint (format attribute is {attrs.get('format')!r})",
            where,
            "pass a checkpoint written by ldectl",
        )
    version = str(attrs.get("format_version", ""))
    match = _VERSION.match(version)
    if match is None:
        raise CheckpointError(f"checkpoint format_version {version!r} is not major.minor", where, FIX_DAMAGED)
    major, ours = int(match.group(1)), int(FORMAT_VERSION.split(".")[0])
    if major > ours:
        raise CheckpointError(
            f"checkpoint format {version} is newer than this ldectl ({ours}.x)",
            where,
            "upgrade ldectl (pip install -U ldectl)",
        )
    if major < ours:
        raise CheckpointError(
            f"checkpoint format {version} is older than this ldectl supports ({ours}.x)",
            where,
            "load it with the ldectl version that wrote it",
        )


def _refuse_foreign_storage(group: h5py.Group, where: str) -> None:
    """Walk every link without following any; refuse anything that reaches outside the file."""
    for name in group:
        link = group.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise CheckpointError(
                f"checkpoint contains an external link {group.name}/{name} -> {link.filename}",
                where,
                "checkpoints must be self-contained; do not load this file",
            )
        if isinstance(link, h5py.SoftLink):
            raise CheckpointError(
                f"checkpoint contains a soft link {group.name}/{name} -> {link.path}",
                where,
                "checkpoints must not contain links; do not load this file",
            )
        member = group[name]
        if isinstance(member, h5py.Group):
            _refuse_foreign_storage(member, where)
        elif isinstance(member, h5py.Dataset) and (member.external or member.is_virtual):
            raise CheckpointError(
                f"checkpoint dataset {member.name} stores its data in another file",
                where,
                "checkpoints must be self-contained; do not load this file",
            )


def _datasets(f: h5py.File, group_name: str) -> Iterator[tuple[str, h5py.Dataset]]:
    group = f.get(group_name)
    if not isinstance(group, h5py.Group):
        raise ValueError(f"missing group /{group_name}")
    stack: list[tuple[str, h5py.Group]] = [("", group)]
    while stack:
        prefix, current = stack.pop()
        for name in current:
            member = current[name]
            key = f"{prefix}{name}"
            if isinstance(member, h5py.Group):
                stack.append((f"{key}/", member))
            else:
                yield key, member


def _member_names(f: h5py.File, group_name: str) -> list[str]:
    group = f.get(group_name)
    if not isinstance(group, h5py.Group):
        raise ValueError(f"missing group /{group_name}")
    return list(group)


def _read_array(ds: h5py.Dataset) -> np.ndarray:
    if ds.dtype.kind not in _TENSOR_KINDS:
        raise ValueError(f"dataset {ds.name} has dtype {ds.dtype}, not a tensor dtype")
    value = ds[()]
    if isinstance(value, h5py.Empty):
        raise ValueError(f"dataset {ds.name} has no data")
    array = np.asarray(value)
    return np.ascontiguousarray(array.astype(array.dtype.newbyteorder("<"), copy=False)).reshape(array.shape)


def _read_text(group: h5py.Group, name: str) -> str:
    ds = group.get(name)
    if not isinstance(ds, h5py.Dataset) or ds.dtype.kind != "O":
        raise ValueError(f"missing string dataset {name!r}")
    return str(ds.asstr()[()])


def _attr_value(value: object) -> AttrValue:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, str | int | float | bool):
        return value
    raise ValueError(f"root attribute has unsupported type {type(value).__name__}")


def _looks_like_hdf5(path: Path) -> bool:
    try:
        return bool(h5py.is_hdf5(path))
    except OSError:
        return False


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


# ---------------------------------------------------------------------------
# files


def _open_h5(path: Path, mode: str) -> h5py.File:
    # Checkpoints are write-once and temp files private, so HDF5's own file
    # locking only adds failures (it is unsupported on many network filesystems).
    try:
        return h5py.File(path, mode, locking=False)
    except (TypeError, ValueError):  # h5py or HDF5 without the locking option
        return h5py.File(path, mode)
