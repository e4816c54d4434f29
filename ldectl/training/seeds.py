"""The random streams of a training run, all drawn from the experiment seed.

Stream numbers are fixed, so a seed means the same initial weights, the same
exploration and the same replay draws in every version that keeps them.
Training episode k of an experiment with seed s uses episode seed
``train_seed_offset + s·2^32 + k``.
"""

from __future__ import annotations

import numpy as np

from ldectl.errors import UsageError
from ldectl.specs.limits import SEEDS_PER_EXPERIMENT

STREAM_INIT, STREAM_EXPLORE, STREAM_REPLAY = 1, 2, 3
__all__ = ["SEEDS_PER_EXPERIMENT", "STREAM_EXPLORE", "STREAM_INIT", "STREAM_REPLAY", "derive_seed"]


def derive_seed(seed: int, stream: int) -> int:
    """A 63-bit seed for one random stream of an experiment."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def parse_seed_list(text: str) -> list[int]:
    """``0-4``, ``0,3,7`` or a mix (``0-2,9``) → the seeds in order, each once.

    Raises:
        UsageError: not such a list, a reversed range or a repeated seed.
    """
    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        first, dash, last = part.partition("-")
        try:
            low, high = int(first), int(last if dash else first)
        except ValueError:
            raise UsageError(f"--seeds {text!r}", "command line", "give seeds as 0-4, 0,3,7 or a mix like 0-2,9") from None
        if low < 0 or high < low:
            raise UsageError(f"--seeds {text!r}: {part!r} is not a range of non-negative seeds", "command line",
                             "write ranges low-high, e.g. 0-4")
        seeds.extend(range(low, high + 1))
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r} names a seed twice", "command line", "give each seed once")
    return seeds
