"""Tensor bundles that cross the simulator boundary: observations and step results.

Shapes use B environments, N drones, K = max_neighbours, M = max_obstacles
(the observation's M, not the world's obstacle count).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

SELF_DIM = 12  # v_i (3), slot - p_i (3), goal - p_i (3), p_i scaled to [-1, 1] over the airspace (3)
SLOT_OFFSET = slice(3, 6)  # where (slot − p_i) / position_scale sits within the self features
NEIGHBOUR_DIM = 6  # p_j - p_i (3), v_j (3)
OBSTACLE_DIM = 7  # p_k - p_i (3), v_k (3), r_k (1)


@dataclass
class Observation:
    """What every drone sees, scaled for the network (docs/task.md#sensing-and-observations).

    Relative positions and radii are divided by ``observation.position_scale``,
    velocities by ``observation.velocity_scale``. Padded entries are zero and
    their mask is False. Neighbours and obstacles are sorted nearest first.

    - ``self_features``:   (B, N, 12)
    - ``neighbours``:      (B, N, K, 6)
    - ``neighbour_mask``:  (B, N, K) bool
    - ``obstacles``:       (B, N, M, 7)
    - ``obstacle_mask``:   (B, N, M) bool
    """

    self_features: torch.Tensor
    neighbours: torch.Tensor
    neighbour_mask: torch.Tensor
    obstacles: torch.Tensor
    obstacle_mask: torch.Tensor

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def map(self, fn) -> Observation:  # type: ignore[no-untyped-def]
        """Apply ``fn`` to every tensor (indexing, ``.to(device)``, ``.clone()``)."""
        return Observation(**{k: fn(v) for k, v in self.tensors().items()})

    @property
    def batch_shape(self) -> tuple[int, int]:
        b, n, _ = self.self_features.shape
        return b, n
