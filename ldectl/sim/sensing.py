"""Imperfect sensing: Gaussian noise on what each drone observes, and a sensing latency.

Both act on the :class:`~ldectl.sim.types.Observation` only; the world's
state, rewards and metrics stay exact.

Noise (``observation.position_noise`` σ_p metres, ``velocity_noise`` σ_v m/s),
drawn afresh every step:

- the drone's own position estimate is off by one error e (3 numbers, std σ_p),
  which shifts its slot offset and goal offset by −e and its airspace position
  by +e together; its own velocity is off by an error of std σ_v;
- every sensed neighbour and obstacle entry gets its own errors on its
  relative position (σ_p) and velocity (σ_v); radii, masks and padding stay
  exact.

Every number is a Gaussian of the stateless hash (Box–Muller on two uniforms)
of (episode seed, step, drone, entry, component), so an episode's noise is the
same at any batch position, on any device, and on replay.

Latency (``observation.latency_steps`` k): the observation returned after step
t is the one of the state after step t − k; right after a reset every delayed
slot holds the reset state's observation.
"""

from __future__ import annotations

import math

import torch

from ldectl.sim.hashing import STREAM_SENSING, combine, seed_key, uniform
from ldectl.sim.types import Observation
from ldectl.specs.scenario import ObservationSpec

_OWN = 6  # own position error (3), own velocity error (3)
_ENTRY = 6  # per neighbour or obstacle: relative position error (3), velocity error (3)


class SensingNoise:
    """Adds the sensing noise of an observation spec to observations of K neighbours and M obstacles."""

    def __init__(self, spec: ObservationSpec, inv_extent: torch.Tensor) -> None:
        self.position_noise, self.velocity_noise = spec.position_noise, spec.velocity_noise
        self.inv_p, self.inv_v = 1.0 / spec.position_scale, 1.0 / spec.velocity_scale
        self.inv_extent = inv_extent  # (3,): 2 / (high − low), the scale of the airspace position feature

    @property
    def active(self) -> bool:
        return self.position_noise > 0.0 or self.velocity_noise > 0.0

    def gaussians(self, seeds: torch.Tensor, steps: torch.Tensor, count: int) -> torch.Tensor:
        """``count`` standard normals per environment (B, count) from the episode ``seeds`` (B,) at ``steps`` (B,)."""
        key = combine(combine(seed_key(seeds), STREAM_SENSING), steps)[:, None]  # (B, 1)
        index = torch.arange(count, device=seeds.device, dtype=torch.int64)[None, :]
        u1 = uniform(combine(key, 2 * index))
        u2 = uniform(combine(key, 2 * index + 1))
        return torch.sqrt(-2.0 * torch.log1p(-u1)) * torch.cos((2.0 * math.pi) * u2)

    def __call__(self, obs: Observation, seeds: torch.Tensor, steps: torch.Tensor) -> Observation:
        """``obs`` with noise added in place (its tensors are fresh each step); ``seeds``, ``steps`` (B,) int64."""
        b, n = obs.batch_shape
        k, m = obs.neighbours.shape[2], obs.obstacles.shape[2]
        per_drone = _OWN + _ENTRY * (k + m)
        z = self.gaussians(seeds, steps, n * per_drone).to(obs.self_features.dtype).view(b, n, per_drone)
        sigma = torch.tensor([self.position_noise] * 3 + [self.velocity_noise] * 3, dtype=z.dtype, device=z.device)

        own = z[..., :_OWN] * sigma  # (B, N, 6) metres and m/s
        feats = obs.self_features
        feats[..., 0:3].add_(own[..., 3:6], alpha=self.inv_v)
        feats[..., 3:6].sub_(own[..., 0:3], alpha=self.inv_p)
        feats[..., 6:9].sub_(own[..., 0:3], alpha=self.inv_p)
        feats[..., 9:12].add_(own[..., 0:3] * self.inv_extent.to(z.dtype))

        scale = torch.tensor([self.inv_p] * 3 + [self.inv_v] * 3, dtype=z.dtype, device=z.device)
        entries = z[..., _OWN:].view(b, n, k + m, _ENTRY) * (sigma * scale)
        if k:
            obs.neighbours[..., 0:6].add_(entries[:, :, :k] * obs.neighbour_mask[..., None])
        if m:
            obs.obstacles[..., 0:6].add_(entries[:, :, k:] * obs.obstacle_mask[..., None])
        return obs


class ObservationDelay:
    """The last ``latency_steps`` + 1 observations, oldest first, per environment."""

    def __init__(self, latency_steps: int) -> None:
        self.slots = latency_steps + 1
        self.ring: list[Observation] = []
        self.head = 0  # index of the oldest entry

    def current(self) -> Observation:
        """What the drones sense now: the oldest kept observation."""
        return self.ring[self.head]

    def push(self, fresh: Observation) -> Observation:
        """Keep ``fresh`` (the observation of the new state), drop the oldest; returns what the drones sense now."""
        self.ring[self.head] = fresh
        self.head = (self.head + 1) % self.slots
        return self.current()

    def fill(self, ids: torch.Tensor, fresh: Observation) -> None:
        """Environments ``ids`` (k,) restart: every kept observation of theirs becomes ``fresh``'s rows."""
        if not self.ring:
            self.ring = [fresh.map(torch.clone) for _ in range(self.slots)]
            return
        # out of place: observations handed out earlier stay as they were
        rows = {name: tensor.index_select(0, ids) for name, tensor in fresh.tensors().items()}
        self.ring = [
            Observation(**{name: tensor.index_copy(0, ids, rows[name]) for name, tensor in entry.tensors().items()})
            for entry in self.ring
        ]
