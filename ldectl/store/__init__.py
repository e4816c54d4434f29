"""Persistence: HDF5 checkpoints, the run registry and its SQLite index.

``checkpoint`` owns the checkpoint file format (and imports torch and h5py);
``registry`` owns the registry folder layout, run manifests, metrics logs and
checkpoint bookkeeping; ``index`` owns the derived ``index.sqlite`` cache;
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
    from ldectl.store.checkpoint import (
        FORMAT_VERSION,
        Checkpoint,
        join_state,
        load_checkpoint,
        restore_rng_state,
        rng_state_tensors,
        save_checkpoint,
        split_state,
    )

_CHECKPOINT_NAMES = frozenset(
    {
        "FORMAT_VERSION",
        "Checkpoint",
        "join_state",
        "load_checkpoint",
        "restore_rng_state",
        "rng_state_tensors",
        "save_checkpoint",
        "split_state",
    }
)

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
    if name in _CHECKPOINT_NAMES:
        return getattr(importlib.import_module("ldectl.store.checkpoint"), name)
    raise AttributeError(f"module 'ldectl.store' has no attribute {name!r}")
