"""Where an episode starts: the jittered spawn grid and the slot each drone flies to (docs/task.md#drones).

Runs at reset on the CPU in float64 (a per-environment loop is fine here: it is
not the step). Jitter comes from the stateless hash, so a seed gives the same
spawn whatever else is in the batch.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ldectl.sim.hashing import STREAM_JITTER, combine, seed_key, uniform


def spawn_positions(grid: np.ndarray, jitter: float, seeds: torch.Tensor) -> np.ndarray:
    """Spawn points ``(k, N, 3)``: the points ``grid`` ``(N, 3)`` (the scenario's ``spawn_points``) plus uniform
    jitter in [−jitter, jitter] on x and y.

    ``seeds``: (k,) CPU int64 episode seeds.
    """
    num_agents = len(grid)
    k = seeds.numel()
    key = combine(seed_key(seeds.reshape(k, 1, 1)), STREAM_JITTER)
    drone = torch.arange(num_agents, dtype=torch.int64).reshape(1, -1, 1)
    axis = torch.arange(2, dtype=torch.int64).reshape(1, 1, 2)
    u = uniform(combine(combine(key, drone), axis)).numpy()  # (k, N, 2)
    out = np.broadcast_to(grid, (k, num_agents, 3)).copy()
    out[..., :2] += (2.0 * u - 1.0) * jitter
    return out


def assign_slots(start: np.ndarray, slots: np.ndarray, method: str, planar: bool) -> np.ndarray:
    """Slot target of each drone ``(k, N, 3)`` for start points ``(k, N, 3)`` and slots ``(N, 3)``.

    ``hungarian`` minimises the total squared distance per environment (docs/task.md#formations,
    ours); ``fixed`` sends drone i to slot i; ``opposite`` (for a swarm spawned
    on the formation, drone i on slot i) sends drone i to the slot across the
    centre: the minimum-cost matching of each slot's point reflection through the
    formation centre to the slots, exact for point-symmetric formations (ours).
    Planar worlds match on x, y only: their drones never fly the altitude difference.
    """
    k, n, _ = start.shape
    dims = 2 if planar else 3
    if method == "fixed":
        return np.broadcast_to(slots, (k, n, 3)).copy()
    if method == "opposite":
        mirrored = 2.0 * slots.mean(axis=0) - slots
        diff = mirrored[:, None, :dims] - slots[None, :, :dims]
        _, cols = linear_sum_assignment(np.einsum("ijd,ijd->ij", diff, diff))
        return np.broadcast_to(slots[cols], (k, n, 3)).copy()
    if method != "hungarian":
        raise ValueError(f"unknown slot assignment {method!r}; use 'hungarian', 'fixed' or 'opposite'")
    diff = start[:, :, None, :dims] - slots[None, None, :, :dims]
    cost = np.einsum("kijd,kijd->kij", diff, diff)
    out = np.empty((k, n, 3))
    for e in range(k):
        rows, cols = linear_sum_assignment(cost[e])
        out[e, rows] = slots[cols]
    return out
