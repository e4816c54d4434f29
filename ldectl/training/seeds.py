"""The random streams of a training run, all drawn from the experiment seed.

Stream numbers are fixed, so a seed means the same initial weights, the same
exploration and the same replay draws in every version that keeps them.
Training episode k of an experiment with seed s uses episode seed
``train_seed_offset + s·2^32 + k``.
"""

from __future__ import annotations

import numpy as np

from ldectl.specs.limits import SEEDS_PER_EXPERIMENT

STREAM_INIT, STREAM_EXPLORE, STREAM_REPLAY = 1, 2, 3
__all__ = ["SEEDS_PER_EXPERIMENT", "STREAM_EXPLORE", "STREAM_INIT", "STREAM_REPLAY", "derive_seed"]


def derive_seed(seed: int, stream: int) -> int:
    """A 63-bit seed for one random stream of an experiment."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)[0] >> np.uint64(1))
