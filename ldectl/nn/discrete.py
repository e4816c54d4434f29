"""The discrete velocity set as a table of commands: action index → velocity in m/s."""

from __future__ import annotations

import itertools
import math

import torch

from ldectl.specs.actions import DiscreteVelocitySpec
from ldectl.specs.scenario import DroneSpec


def lattice_directions(dims: int) -> torch.Tensor:
    """The unit directions (D, dims) of the 3^dims lattice without its centre: 26 in 3-D, 8 in 2-D."""
    steps = [torch.tensor(p, dtype=torch.float32) for p in itertools.product((-1.0, 0.0, 1.0), repeat=dims) if any(p)]
    table = torch.stack(steps)
    return table / table.norm(dim=-1, keepdim=True)


class VelocityTable:
    """``table`` (U, dims): the commanded velocity of each discrete action; hover, when included, is action 0."""

    def __init__(self, spec: DiscreteVelocitySpec, drone: DroneSpec, *, dt: float, arrival_radius: float) -> None:
        if max(spec.speeds) > drone.v_max:
            raise ValueError(f"discrete speed {max(spec.speeds)} m/s exceeds the drone's v_max {drone.v_max} m/s")
        landing = min(spec.speeds) * dt * math.sqrt(drone.action_dims) / 2.0
        if landing > arrival_radius:
            raise ValueError(
                f"the slowest discrete speed {min(spec.speeds)} m/s leaves up to {landing:.3g} m to the slot, more than the "
                f"arrival radius {arrival_radius} m; add a speed of at most "
                f"{2.0 * arrival_radius / (dt * math.sqrt(drone.action_dims)):.3g} m/s"
            )
        directions = lattice_directions(drone.action_dims)
        rows = [directions * speed for speed in spec.speeds]
        if spec.hover:
            rows.insert(0, torch.zeros(1, drone.action_dims))
        self.table = torch.cat(rows)

    @property
    def size(self) -> int:
        """The number of actions U."""
        return int(self.table.shape[0])

    def velocities(self, index: torch.Tensor) -> torch.Tensor:
        """Commands (..., dims) in m/s of action indices (...) (int64)."""
        return self.table.to(index.device)[index]
