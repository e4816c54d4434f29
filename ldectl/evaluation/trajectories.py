"""Recording an evaluation's trajectories and writing them to HDF5 (``eval --save-trajectories``).

The file holds, for T recorded states (the spawn state, then one per step),
B episodes, N drones and M obstacle slots:

- ``positions``, ``velocities`` (T, B, N, 3) float32; ``obstacle_positions``
  (T, B, M, 3); ``collided``, ``arrived`` (T, B, N) bool (collided: at least
  once so far); ``time`` (T, B) seconds;
- ``slot_targets`` (B, N, 3), ``obstacle_radius`` and ``obstacle_mask`` (B, M),
  fixed for an episode; ``steps`` (B,) the length of each episode and
  ``seeds`` (B,);
- root attrs ``format="ldectl.trajectories"``, ``format_version``, ``dt``,
  ``policy``, ``scenario``, ``formation``, ``episodes``, ``seed``,
  ``energy_model``.

After an episode ends its frames repeat its last state, so ``[:steps[b] + 1]``
is episode b's own trajectory. Plain datasets only: no pickle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

TRAJECTORY_FORMAT = "ldectl.trajectories"
TRAJECTORY_FORMAT_VERSION = 1

_PER_STEP = ("positions", "velocities", "obstacle_positions", "collided", "arrived", "time")


class TrajectoryRecorder:
    """Copies the world's state to host memory once per step (the spawn state on creation)."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self.frames: dict[str, list[torch.Tensor]] = {key: [] for key in _PER_STEP}
        self.steps = torch.zeros(world.num_envs, dtype=torch.int64)
        self.slot_targets = world.slot_targets.detach().to("cpu", torch.float32).clone()
        self.obstacle_radius = world.obstacle_radius.detach().to("cpu", torch.float32).clone()
        self.obstacle_mask = world.obstacle_mask.detach().to("cpu").clone()
        self.seeds = torch.as_tensor(world.seeds).detach().to("cpu", torch.int64).clone()
        self._append(torch.zeros(world.num_envs, dtype=torch.bool))

    def record(self, finished_before: torch.Tensor) -> None:
        """Append the state after a step; envs that had ``finished_before`` (B,) repeat their last frame."""
        frozen = finished_before.detach().cpu()
        self.steps += (~frozen).to(torch.int64)
        self._append(frozen)

    def _append(self, frozen: torch.Tensor) -> None:
        w = self.world
        current = {
            "positions": w.positions.detach().to("cpu", torch.float32),
            "velocities": w.velocities.detach().to("cpu", torch.float32),
            "obstacle_positions": w.obstacle_positions.detach().to("cpu", torch.float32),
            "collided": w.collided.detach().cpu(),
            "arrived": w.arrived.detach().cpu(),
            "time": w.time.detach().to("cpu", torch.float64),
        }
        for key, value in current.items():
            frames = self.frames[key]
            if frames and bool(frozen.any()):
                keep = frozen.reshape(-1, *([1] * (value.dim() - 1)))
                value = torch.where(keep, frames[-1], value)
            frames.append(value.clone())

    def write(self, path: Path, attrs: dict[str, Any]) -> None:
        """Write the recorded trajectories to ``path`` (see the module docstring)."""
        import h5py

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            f.attrs["format"] = TRAJECTORY_FORMAT
            f.attrs["format_version"] = TRAJECTORY_FORMAT_VERSION
            for key, value in attrs.items():
                f.attrs[key] = value
            for key, frames in self.frames.items():
                f.create_dataset(key, data=torch.stack(frames).numpy(), compression="gzip", compression_opts=1)
            f.create_dataset("slot_targets", data=self.slot_targets.numpy())
            f.create_dataset("obstacle_radius", data=self.obstacle_radius.numpy())
            f.create_dataset("obstacle_mask", data=self.obstacle_mask.numpy())
            f.create_dataset("steps", data=self.steps.numpy())
            f.create_dataset("seeds", data=self.seeds.numpy())


def read_trajectories(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The attrs and arrays of a file written by :class:`TrajectoryRecorder`."""
    import h5py

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != TRAJECTORY_FORMAT:
            raise ValueError(f"{path} is not an ldectl trajectory file (format {f.attrs.get('format')!r})")
        attrs = {key: (value.item() if hasattr(value, "item") else value) for key, value in f.attrs.items()}
        arrays = {key: f[key][()] for key in f.keys()}
    return attrs, arrays
