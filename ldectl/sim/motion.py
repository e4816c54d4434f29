"""Obstacle motion, batched: the five motion kinds of docs/task.md#obstacles as one formula.

Every obstacle's centre is written as

    c(t) = q(t) + S·sin(ωt + φ) + C·cos(ωt + φ)

where ``q`` is a drifting base point integrated with velocity ``u`` (reflected
at the airspace walls) and ``S``, ``C`` are fixed vectors:

- ``static``: u = 0, S = C = 0;
- ``linear``: u = the velocity, S = C = 0; q reflects off the walls of Ω
  (the centre is mirrored back inside and that velocity component flips);
- ``harmonic``: S = A·axis, C = 0 (p₀ + A·sin(ωt + φ)·axis);
- ``circular``: C = R·e₁, S = R·e₂ with (e₁, e₂) spanning the plane;
- ``random_walk``: u = speed·(cos θ, sin θ, 0); before each step's move, with
  probability p, θ is redrawn uniformly in [0, 2π) from a hash of (episode
  seed, obstacle index, step), so no per-environment generator is needed.
  The drift reflects at the walls like ``linear``.

Time convention: the state after ``k`` steps is at t = k·dt; step k → k+1
moves the obstacles to t = (k+1)·dt. Velocities are exact derivatives
(closed-form kinds) or the drift velocity in force during the last step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ldectl.sim.hashing import STREAM_WALK, combine, mix32, seed_key, uniform
from ldectl.specs.obstacles import ObstacleSpec

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


@dataclass
class ObstacleLayout:
    """Motion parameters of the obstacles of ``k`` environments, padded to ``M`` (NumPy, float64).

    Shapes: vectors ``(k, M, 3)``, scalars ``(k, M)``. Random-walk headings are
    not part of a layout: they come from the episode seed when it is loaded.
    """

    base: np.ndarray  # q at t = 0
    drift: np.ndarray  # u (linear velocity; random walks get theirs at load time)
    sin_vec: np.ndarray  # S
    cos_vec: np.ndarray  # C
    omega: np.ndarray
    phase: np.ndarray
    radius: np.ndarray
    mask: np.ndarray  # bool: a real obstacle, not padding
    walk: np.ndarray  # bool: a random walk
    walk_speed: np.ndarray
    walk_turn: np.ndarray

    @classmethod
    def empty(cls, k: int, m: int) -> ObstacleLayout:
        v = lambda: np.zeros((k, m, 3))  # noqa: E731
        s = lambda: np.zeros((k, m))  # noqa: E731
        return cls(v(), v(), v(), v(), s(), s(), s(), np.zeros((k, m), bool), np.zeros((k, m), bool), s(), s())

    @classmethod
    def from_specs(cls, per_env: list[list[ObstacleSpec]], m: int) -> ObstacleLayout:
        """A layout from obstacle lists (one per environment), padded to ``m`` obstacles."""
        out = cls.empty(len(per_env), m)
        for e, obstacles in enumerate(per_env):
            if len(obstacles) > m:
                raise ValueError(f"{len(obstacles)} obstacles do not fit a world padded to {m}")
            for k, ob in enumerate(obstacles):
                out._set(e, k, ob)
        return out

    def _set(self, e: int, k: int, ob: ObstacleSpec) -> None:
        self.base[e, k] = ob.position
        self.radius[e, k] = ob.radius
        self.mask[e, k] = True
        mo = ob.motion
        if mo.kind == "linear":
            self.drift[e, k] = mo.velocity
        elif mo.kind == "harmonic":
            axis = np.asarray(mo.axis, dtype=np.float64)
            self.sin_vec[e, k] = mo.amplitude * axis / np.linalg.norm(axis)
            self.omega[e, k], self.phase[e, k] = mo.omega, mo.phase
        elif mo.kind == "circular":
            a, b = _PLANES[mo.plane]
            self.cos_vec[e, k, a] = mo.radius
            self.sin_vec[e, k, b] = mo.radius
            self.omega[e, k], self.phase[e, k] = mo.omega, mo.phase
        elif mo.kind == "random_walk":
            self.walk[e, k] = True
            self.walk_speed[e, k] = mo.speed
            self.walk_turn[e, k] = mo.turn_probability

    def position_at(self, t: float) -> np.ndarray:
        """Centres ``(k, M, 3)`` at time ``t`` ignoring drift (exact for t = 0)."""
        theta = (self.omega * t + self.phase)[..., None]
        return self.base + self.sin_vec * np.sin(theta) + self.cos_vec * np.cos(theta)


class ObstacleField:
    """The obstacles of B environments as tensors, advanced one step at a time.

    ``has_walk``, ``has_drift`` and ``has_periodic`` say which parts of the
    formula can be non-trivial in this world (fixed by the scenario), so a world
    of static spheres pays nothing per step.
    """

    def __init__(
        self,
        num_envs: int,
        num_obstacles: int,
        low: torch.Tensor,
        high: torch.Tensor,
        dt: float,
        *,
        has_walk: bool,
        has_drift: bool,
        has_periodic: bool,
        device: torch.device,
        dtype: torch.dtype,
    ) -> None:
        b, m = num_envs, num_obstacles
        f = dict(device=device, dtype=dtype)
        self.dt = dt
        self.low, self.high = low, high
        self.two_low, self.two_high = 2.0 * low, 2.0 * high
        self.has_walk, self.has_drift, self.has_periodic = has_walk, has_drift or has_walk, has_periodic
        self.base = torch.zeros(b, m, 3, **f)  # q(t)
        self.drift = torch.zeros(b, m, 3, **f)  # u(t)
        self.sin_vec = torch.zeros(b, m, 3, **f)
        self.cos_vec = torch.zeros(b, m, 3, **f)
        self.omega = torch.zeros(b, m, **f)
        self.phase = torch.zeros(b, m, **f)
        self.radius = torch.zeros(b, m, **f)
        self.mask = torch.zeros(b, m, dtype=torch.bool, device=device)
        self.pad = torch.zeros(b, m, **f)  # 0 for real obstacles, +inf for padding (added to distances)
        self.walk = torch.zeros(b, m, dtype=torch.bool, device=device)
        self.walk_speed = torch.zeros(b, m, **f)
        self.walk_turn = torch.zeros(b, m, **f)
        self.walk_key = torch.zeros(b, m, dtype=torch.int64, device=device)
        self.position = torch.zeros(b, m, 3, **f)
        self.velocity = torch.zeros(b, m, 3, **f)

    def load(self, ids: torch.Tensor, layout: ObstacleLayout, seeds: torch.Tensor) -> None:
        """Install ``layout`` (k envs) into environments ``ids`` (k,) at t = 0, seeded by ``seeds`` (k,) CPU int64."""
        dev = self.base.device
        put = lambda dst, a: dst.index_copy_(0, ids, torch.as_tensor(a).to(device=dev, dtype=dst.dtype))  # noqa: E731
        m = layout.radius.shape[1]
        key = combine(seed_key(seeds.reshape(-1, 1)), STREAM_WALK)
        walk_key = combine(key, torch.arange(m, dtype=torch.int64).reshape(1, -1))  # (k, M)
        heading = 2.0 * math.pi * uniform(mix32(combine(walk_key, 0))).numpy()  # step 0 = the initial heading
        drift = layout.drift.copy()
        walk_u = layout.walk_speed[..., None] * np.stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)], -1)
        drift[layout.walk] = walk_u[layout.walk]
        put(self.base, layout.base)
        put(self.drift, drift)
        put(self.sin_vec, layout.sin_vec)
        put(self.cos_vec, layout.cos_vec)
        put(self.omega, layout.omega)
        put(self.phase, layout.phase)
        put(self.radius, layout.radius)
        put(self.mask, layout.mask)
        put(self.pad, np.where(layout.mask, 0.0, np.inf))
        put(self.walk, layout.walk)
        put(self.walk_speed, layout.walk_speed)
        put(self.walk_turn, layout.walk_turn)
        put(self.walk_key, walk_key)
        self._write_pose(ids, self.phase[ids])  # t = 0

    def _write_pose(self, ids: torch.Tensor, theta: torch.Tensor) -> None:
        s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
        sv, cv, om = self.sin_vec[ids], self.cos_vec[ids], self.omega[ids][..., None]
        self.position.index_copy_(0, ids, self.base[ids] + sv * s + cv * c)
        self.velocity.index_copy_(0, ids, self.drift[ids] + om * (sv * c - cv * s))

    def advance(self, step: torch.Tensor, time: torch.Tensor) -> None:
        """Move every environment's obstacles to step ``step`` (B,) int64 at time ``time`` (B,) seconds."""
        if self.has_walk:
            h = combine(self.walk_key, step[:, None])
            turn = self.walk & (uniform(h).to(self.walk_turn.dtype) < self.walk_turn)
            heading = uniform(mix32(h)).to(self.walk_speed.dtype) * (2.0 * math.pi)
            new = torch.stack([torch.cos(heading), torch.sin(heading), torch.zeros_like(heading)], -1)
            new.mul_(self.walk_speed[..., None])
            self.drift = torch.where(turn[..., None], new, self.drift)
        if self.has_drift:
            q = self.base.add_(self.drift, alpha=self.dt)
            below, above = q < self.low, q > self.high
            flip = below | above
            torch.where(below, self.two_low - q, q, out=q)
            torch.where(above, self.two_high - q, q, out=q)
            torch.where(flip, -self.drift, self.drift, out=self.drift)
        if self.has_periodic:
            theta = torch.addcmul(self.phase, self.omega, time[:, None])
            s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
            torch.addcmul(self.base, self.sin_vec, s, out=self.position)
            self.position.addcmul_(self.cos_vec, c)
            torch.mul(self.sin_vec, c, out=self.velocity)
            self.velocity.addcmul_(self.cos_vec, s, value=-1.0)
            self.velocity.mul_(self.omega[..., None]).add_(self.drift)
        elif self.has_drift:
            self.position.copy_(self.base)
            self.velocity.copy_(self.drift)
