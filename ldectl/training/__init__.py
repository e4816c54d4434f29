"""Training: the trainer loop, the replay buffer, exploration schedules, presets and the throughput bench.

- ``trainer``: :class:`~ldectl.training.trainer.Trainer` (one loop for every
  off-policy learner, exact checkpoint/resume), :func:`~ldectl.training.trainer.train`
  (a run from start to end in a registry) and :func:`~ldectl.training.trainer.load_policy`.
- ``replay``: the batched ring buffer of joint transitions.
- ``exploration``: the decaying Gaussian noise schedule and warm-up actions.
- ``presets``: building the experiment from a config file, ``--preset`` and flags.
- ``bench``: frames and updates per second of the whole loop.

Names are imported lazily, so importing the package does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Trainer": "ldectl.training.trainer",
    "TrainResult": "ldectl.training.trainer",
    "train": "ldectl.training.trainer",
    "load_policy": "ldectl.training.trainer",
    "ReplayBuffer": "ldectl.training.replay",
    "NoiseSchedule": "ldectl.training.exploration",
    "PRESETS": "ldectl.training.presets",
    "TrainOverrides": "ldectl.training.presets",
    "resolve_experiment": "ldectl.training.presets",
    "bench_train": "ldectl.training.bench",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ldectl.training' has no attribute {name!r}")
