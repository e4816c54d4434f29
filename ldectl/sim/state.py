"""The global state a centralised mixer reads: every drone and every obstacle of an environment, as sets.

Only training reads it (QMIX's and ROMA's hypernetworks); the drones fly on
their own observations. It is kept as two padded sets rather than one flat
vector, so a network over it can pool them and work for any N and M:

- ``drones`` (B, N, 13), one row per drone: position scaled to [−1, 1] over Ω (3),
  velocity / velocity_scale (3), the slot offset x = (slot − p)/position_scale
  as x / max(1, ‖x‖) (3) and log(1 + ‖x‖) (1), the distance to the nearest other
  drone and to the nearest obstacle surface, each / position_scale and clipped
  to [0, 1] (2; 1 when there is none), and the episode's elapsed fraction t/T_max (1);
- ``obstacles`` (B, M, 7), one row per obstacle: centre scaled to [−1, 1] over Ω (3),
  velocity / velocity_scale (3), radius / position_scale (1); ``obstacle_mask`` (B, M)
  marks real obstacles (rows of padding are zeros).

Everything is measured from the world's true state, not from what the drones sense.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from ldectl.sim.world import World

DRONE_STATE_DIM = 13
OBSTACLE_STATE_DIM = 7


@dataclass
class GlobalState:
    """``drones`` (B, N, 13), ``obstacles`` (B, M, 7), ``obstacle_mask`` (B, M) bool; see the module docstring."""

    drones: torch.Tensor
    obstacles: torch.Tensor
    obstacle_mask: torch.Tensor

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def map(self, fn) -> GlobalState:  # type: ignore[no-untyped-def]
        """Apply ``fn`` to every tensor (indexing, reshaping, ``.to(device)``)."""
        return GlobalState(**{k: fn(v) for k, v in self.tensors().items()})


def global_state(world: World) -> GlobalState:
    """The current global state of every environment of ``world``."""
    scenario = world.scenario
    obs_spec = scenario.observation
    dtype, device = world.dtype, world.device
    low = torch.tensor(scenario.airspace.low, dtype=dtype, device=device)
    high = torch.tensor(scenario.airspace.high, dtype=dtype, device=device)
    to_unit = lambda p: (p - low) * (2.0 / (high - low)) - 1.0  # noqa: E731
    inv_pos, inv_vel = 1.0 / obs_spec.position_scale, 1.0 / obs_spec.velocity_scale

    pos, vel = world.positions, world.velocities  # (B, N, 3)
    offset = (world.slot_targets - pos) * inv_pos
    norm = offset.norm(dim=-1, keepdim=True)
    b, n, _ = pos.shape
    gaps = torch.cdist(pos, pos)  # (B, N, N)
    gaps = gaps + torch.diag(torch.full((n,), float("inf"), dtype=dtype, device=device))
    nearest_drone = gaps.amin(-1, keepdim=True) if n > 1 else torch.full((b, n, 1), float("inf"), dtype=dtype, device=device)

    centres, radius, mask = world.obstacle_positions, world.obstacle_radius, world.obstacle_mask  # (B, M, 3), (B, M), (B, M)
    if centres.shape[1] > 0:
        surface = torch.cdist(pos, centres) - radius.unsqueeze(1)  # (B, N, M)
        surface = surface.masked_fill(~mask.unsqueeze(1), float("inf"))
        nearest_obstacle = surface.amin(-1, keepdim=True)
    else:
        nearest_obstacle = torch.full((b, n, 1), float("inf"), dtype=dtype, device=device)
    elapsed = (world.step_count.to(dtype) / world.max_steps).view(b, 1, 1).expand(b, n, 1)
    drones = torch.cat(
        [
            to_unit(pos),
            vel * inv_vel,
            offset / norm.clamp_min(1.0),
            torch.log1p(norm),
            (nearest_drone * inv_pos).clamp(0.0, 1.0),
            (nearest_obstacle * inv_pos).clamp(0.0, 1.0),
            elapsed,
        ],
        dim=-1,
    )
    obstacles = torch.cat([to_unit(centres), world.obstacle_velocities * inv_vel, (radius * inv_pos).unsqueeze(-1)], dim=-1)
    obstacles = torch.where(mask.unsqueeze(-1), obstacles, torch.zeros((), dtype=dtype, device=device))
    return GlobalState(drones=drones, obstacles=obstacles, obstacle_mask=mask)
