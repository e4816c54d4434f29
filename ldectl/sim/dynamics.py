"""How commanded velocities move the drones beyond the paper's first-order model.

The paper's model (``drone.dynamics: first_order``) lives in the world's step
itself: v ← a, p ← p + dt·v. This module holds the options a scenario can
switch on instead:

- :class:`DoubleIntegrator` (``dynamics: double_integrator``): the command is a
  velocity set-point the drone accelerates toward. Per step, with λ = dt / max(τ, dt)
  (τ = ``velocity_lag``),

      Δv = λ·(a − v), clipped to ‖Δv‖ ≤ a_max·dt,
      v′ = v + Δv,     p′ = p + dt·(v + v′)/2,

  the exact motion under the step's constant acceleration Δv/dt. With τ = 0 and
  no ``a_max`` the velocity reaches the command in one step, like first-order
  dynamics, but the position moves by the mean of the old and new velocities.
- :class:`CommandDelay` (``drone.command_latency_steps: k``): the command given
  at step t takes effect at step t + k; a reset fills the queue with zero commands.

Planar worlds (``action_dims: 2``) integrate x and y only.
"""

from __future__ import annotations

import torch

from ldectl.specs.scenario import DroneSpec


class DoubleIntegrator:
    """Second-order drone dynamics with an acceleration limit and a velocity lag (see the module docstring)."""

    def __init__(self, drone: DroneSpec, dt: float) -> None:
        self.dt = dt
        self.blend = drone.step_blend(dt)
        self.max_change = None if drone.a_max is None else drone.a_max * dt

    def advance(self, position: torch.Tensor, velocity: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        """Move ``position`` and ``velocity`` (B, N, 3, written in place) one step toward ``command``
        (B, N, D) m/s, already speed-limited; returns the step's mean velocity (B, N, 3), displacement / dt."""
        d = command.shape[-1]
        v = velocity[..., :d]
        change = command - v
        if self.blend != 1.0:
            change = change * self.blend
        if self.max_change is not None:
            norm = torch.linalg.vector_norm(change, dim=-1, keepdim=True)
            change = change * (self.max_change / norm.clamp_min(self.max_change))
        mean = velocity.clone()
        mean[..., :d] = v + 0.5 * change
        position.add_(mean, alpha=self.dt)
        v.add_(change)
        return mean


class CommandDelay:
    """A queue of the last ``steps`` commands (steps, B, N, D) per environment."""

    def __init__(self, steps: int, num_envs: int, num_agents: int, dims: int, *, device: torch.device,
                 dtype: torch.dtype) -> None:
        self.queue = torch.zeros(steps, num_envs, num_agents, dims, device=device, dtype=dtype)
        self.head = 0

    def push(self, command: torch.Tensor) -> torch.Tensor:
        """Queue ``command`` (B, N, D) and return the one given ``steps`` steps ago."""
        due = self.queue[self.head].clone()
        self.queue[self.head] = command
        self.head = (self.head + 1) % self.queue.shape[0]
        return due

    def clear(self, ids: torch.Tensor) -> None:
        """Environments ``ids`` start over: nothing is in flight for them."""
        self.queue[:, ids] = 0.0
