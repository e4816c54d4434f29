"""Stateless, counter-based random numbers: a 32-bit integer hash of (seed, stream, counters).

Every random number of an episode (spawn jitter, random-walk headings, the
random-scenario layout) is a pure function of the episode seed and a few
integer counters, never of a generator's hidden state. That is what makes an
episode the same at any batch position, batch size, device and machine, and
lets the step draw per-environment random numbers without a loop.

The hash works in 32-bit lanes held in signed 64-bit integers: every product is
a value below 2^32 times a constant below 2^27, so nothing overflows and the
arithmetic is exact on Python ints, NumPy ``int64`` arrays and torch ``int64``
tensors alike (one function serves all three).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

from ldectl.specs.limits import SEED_MAX

MASK32 = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9
_MUL = 0x045D9F3B  # a well-mixing odd multiplier below 2^27
_U24 = 1.0 / float(1 << 24)

# Stream ids: one per use, so two uses never share numbers.
STREAM_JITTER = 1
STREAM_WALK = 2
STREAM_LAYOUT = 3
STREAM_SENSING = 4
STREAM_FORMATION_DRAW = 5  # which formation of a mix an episode flies
STREAM_SCENARIO_DRAW = 6  # which scenario of a mix an episode flies


IntLike = TypeVar("IntLike", int, np.ndarray, torch.Tensor)


def mix32(x: IntLike) -> IntLike:
    """Scramble values in [0, 2^32) into [0, 2^32) (a bijection)."""
    x = x ^ (x >> 16)
    x = (x * _MUL) & MASK32
    x = x ^ (x >> 16)
    x = (x * _MUL) & MASK32
    return x ^ (x >> 16)


def combine(h: IntLike, v: IntLike | int) -> IntLike:
    """Fold a counter ``v`` in [0, 2^32) into hash state ``h``."""
    return mix32(((h ^ v) + _GOLDEN) & MASK32)


def seed_key(seed: IntLike) -> IntLike:
    """Hash state of an episode seed in [0, 2^63)."""
    return combine(combine(0, seed & MASK32), (seed >> 32) & MASK32)


def uniform(h: IntLike) -> IntLike:
    """A uniform number in [0, 1) with 24 exact bits from hash state ``h`` (float64 for ints/NumPy,
    the tensor's float64 for torch: cast to the working dtype afterwards, exactly)."""
    top = h >> 8
    if isinstance(top, torch.Tensor):
        return top.to(torch.float64) * _U24
    if isinstance(top, np.ndarray):
        return top.astype(np.float64) * _U24
    return float(top) * _U24


def check_seeds(seeds: object, expected: int, what: str = "seeds") -> torch.Tensor:
    """Episode seeds as a CPU int64 tensor of length ``expected``; each in [0, 2^63)."""
    if isinstance(seeds, torch.Tensor):
        t = seeds.detach().to("cpu")
        if t.dtype.is_floating_point or t.dtype == torch.bool:
            raise ValueError(f"{what} must be integers, got a {t.dtype} tensor")
        t = t.to(torch.int64).reshape(-1)
    else:
        values = list(seeds)  # type: ignore[call-overload]
        for s in values:
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)):
                raise ValueError(f"{what} must be integers, got {s!r}")
            if not 0 <= int(s) <= SEED_MAX:
                raise ValueError(f"seed {int(s)} is outside [0, 2^63); use a non-negative 63-bit integer")
        t = torch.tensor([int(s) for s in values], dtype=torch.int64)
    if t.numel() != expected:
        raise ValueError(f"got {t.numel()} {what} for {expected} environments; give one seed per environment")
    if t.numel() and int(t.min()) < 0:
        raise ValueError(f"seed {int(t.min())} is negative; use a non-negative 63-bit integer")
    return t


class CounterStream:
    """Sequential uniform numbers from one (seed, stream) pair: the i-th draw is
    ``uniform(combine(key, i))``. Used where the number of draws is data-dependent
    (rejection sampling of random layouts)."""

    def __init__(self, seed: int, stream: int) -> None:
        self._key = combine(seed_key(int(seed)), stream)
        self._count = 0

    def draw(self, n: int) -> np.ndarray:
        """The next ``n`` uniforms in [0, 1), float64."""
        counters = np.arange(self._count, self._count + n, dtype=np.int64)
        self._count += n
        return uniform(combine(np.int64(self._key), counters))
