"""Initial weights from a seed, without touching the global random generator: what every learner's builder uses."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def seeded(seed: int | None) -> Iterator[None]:
    """Draw initial weights from ``torch.manual_seed(seed)`` without touching the global RNG (no seed: the global RNG).

    Weights are drawn on the CPU, so a seed gives the same networks on every device.
    """
    with torch.random.fork_rng(devices=[], enabled=seed is not None):
        if seed is not None:
            torch.manual_seed(seed)
        yield
