"""Persistence: HDF5 checkpoints, the run registry and its SQLite index.

``checkpoint`` owns the checkpoint file format (and imports torch and h5py),
``state_tensors`` torch state as the named tensors a checkpoint holds;
``registry`` owns the registry folder layout, ``run`` one run folder (manifest,
metrics log, checkpoint bookkeeping), ``run_files`` run ids, labels and the
manifest's file format; ``index`` owns the derived ``index.sqlite`` cache;
``metrics_log`` what a metrics log means to a reader (resume markers) and
``metrics_h5`` its HDF5 copy; ``footprint`` disk use and garbage collection;
``compression`` how tensors are stored compressed.
The checkpoint names are imported lazily, so listing runs never pays for
importing torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ldectl.store.index import RunIndex
from ldectl.store.registry import (
    LABEL_RE,
    RUN_ID_RE,
    RUN_STATUSES,
    Registry,
    Run,
    default_registry_root,
    new_run_id,
    validate_label,
)

if TYPE_CHECKING:
    from ldectl.store.checkpoint import FORMAT_VERSION, Checkpoint, load_checkpoint, save_checkpoint
    from ldectl.store.state_tensors import join_state, restore_rng_state, rng_state_tensors, split_state

_LAZY_NAMES = {  # name -> module: these import torch
    "FORMAT_VERSION": "ldectl.store.checkpoint",
    "Checkpoint": "ldectl.store.checkpoint",
    "load_checkpoint": "ldectl.store.checkpoint",
    "save_checkpoint": "ldectl.store.checkpoint",
    "join_state": "ldectl.store.state_tensors",
    "restore_rng_state": "ldectl.store.state_tensors",
    "rng_state_tensors": "ldectl.store.state_tensors",
    "split_state": "ldectl.store.state_tensors",
}

__all__ = [
    "FORMAT_VERSION",
    "LABEL_RE",
    "RUN_ID_RE",
    "RUN_STATUSES",
    "Checkpoint",
    "Registry",
    "Run",
    "RunIndex",
    "default_registry_root",
    "join_state",
    "load_checkpoint",
    "new_run_id",
    "restore_rng_state",
    "rng_state_tensors",
    "save_checkpoint",
    "split_state",
    "validate_label",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY_NAMES:
        return getattr(importlib.import_module(_LAZY_NAMES[name]), name)
    raise AttributeError(f"module 'ldectl.store' has no attribute {name!r}")
