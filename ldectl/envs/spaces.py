"""Gymnasium spaces for the swarm and the conversions from ``Observation`` tensors.

One drone's observation is five arrays (docs/task.md#sensing-and-observations): its own features, the K
nearest neighbours, their mask, the M nearest obstacles and their mask. The
single-swarm env exposes them as a ``Dict`` of float32 boxes with a leading
drone axis; the PettingZoo env flattens one drone's five arrays into one vector
in the order of :data:`OBSERVATION_KEYS`.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from ldectl.sim.types import Observation

OBSERVATION_KEYS = ("self_features", "neighbours", "neighbour_mask", "obstacles", "obstacle_mask")
_MASK_KEYS = ("neighbour_mask", "obstacle_mask")


def drone_shapes(obs: Observation) -> dict[str, tuple[int, ...]]:
    """Shape of each observation array for one drone (the B and N axes dropped)."""
    return {key: tuple(t.shape[2:]) for key, t in obs.tensors().items()}


def swarm_observation_space(obs: Observation) -> spaces.Dict:
    """``Dict`` space of one swarm: every array has a leading axis of N drones."""
    _, n = obs.batch_shape
    parts: dict[str, spaces.Space] = {}
    for key, shape in drone_shapes(obs).items():
        if key in _MASK_KEYS:
            parts[key] = spaces.Box(0.0, 1.0, (n, *shape), np.float32)
        else:
            parts[key] = spaces.Box(-np.inf, np.inf, (n, *shape), np.float32)
    return spaces.Dict({key: parts[key] for key in OBSERVATION_KEYS})


def flat_drone_size(obs: Observation) -> int:
    """Length of one drone's flattened observation."""
    return int(sum(int(np.prod(shape)) for shape in drone_shapes(obs).values()))


def flat_drone_observation_space(obs: Observation) -> spaces.Box:
    """Box of one drone's flattened observation (see :func:`flatten_per_drone`)."""
    return spaces.Box(-np.inf, np.inf, (flat_drone_size(obs),), np.float32)


def action_space(v_min: float, v_max: float, mode: str, n: int, action_dims: int) -> spaces.Box:
    """Velocity commands of N drones in m/s, ``(n, action_dims)``.

    ``ball`` clips the norm to v_max in the world, so each axis may be anywhere in
    ±v_max; ``box`` is the paper's per-axis [v_min, v_max].
    """
    low = v_min if mode == "box" else -v_max
    return spaces.Box(np.float32(low), np.float32(v_max), (n, action_dims), np.float32)


def to_numpy(obs: Observation) -> dict[str, np.ndarray]:
    """Observation tensors as float32 arrays, shapes ``(B, N, ...)``; masks become 0/1."""
    return {key: np.array(t.detach().to("cpu", torch.float32).numpy()) for key, t in obs.tensors().items()}


def flatten_per_drone(obs: Observation) -> np.ndarray:
    """Each drone's five arrays joined into one float32 vector: ``(B, N, D)``."""
    b, n = obs.batch_shape
    pieces = [obs.tensors()[key].detach().to("cpu", torch.float32).reshape(b, n, -1) for key in OBSERVATION_KEYS]
    return torch.cat(pieces, dim=-1).numpy()
