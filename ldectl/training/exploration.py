"""Exploration during collection: the decaying Gaussian noise schedule and warm-up actions.

The paper is silent on exploration (docs/learners.md#lde-maddpg); ours is Gaussian noise on the
commanded velocity whose standard deviation decays linearly in frames from
``noise_start`` to ``noise_end`` (both fractions of v_max; the learner's
``act`` adds it and clips to the action space), and, for the first
``warmup_steps`` frames, actions drawn uniformly from the whole action space.
Every random draw takes an explicit CPU :class:`torch.Generator`, so a resumed
run draws exactly what an uninterrupted one would.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ldectl.specs.experiment import TrainingSpec
from ldectl.specs.scenario import DroneSpec


@dataclass(frozen=True)
class NoiseSchedule:
    """Linear decay of the noise std (a fraction of v_max) from ``start`` to ``end`` over ``decay_frames`` frames."""

    start: float
    end: float
    decay_frames: int

    @classmethod
    def from_spec(cls, training: TrainingSpec) -> NoiseSchedule:
        return cls(start=training.noise_start, end=training.noise_end, decay_frames=training.noise_decay_steps)

    def std(self, frame: int) -> float:
        """Noise std, as a fraction of v_max, after ``frame`` frames."""
        progress = min(max(frame, 0) / self.decay_frames, 1.0)
        return self.start + (self.end - self.start) * progress


def uniform_actions(
    shape: tuple[int, int], drone: DroneSpec, generator: torch.Generator, device: torch.device | str
) -> torch.Tensor:
    """Actions ``(B, N, A)`` in m/s drawn uniformly from the drone's action space.

    ``ball``: uniform over the disc/ball of radius v_max (direction uniform,
    radius ∝ u^(1/A)); ``box``: uniform per axis in [v_min, v_max].
    The generator lives on the CPU (its state is what checkpoints keep); the
    result is moved to ``device``.
    """
    b, n = shape
    dims = drone.action_dims
    if drone.action_space == "box":
        u = torch.rand((b, n, dims), generator=generator)
        actions = drone.v_min + (drone.v_max - drone.v_min) * u
    else:
        direction = torch.randn((b, n, dims), generator=generator)
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        radius = drone.v_max * torch.rand((b, n, 1), generator=generator) ** (1.0 / dims)
        actions = direction * radius
    return actions.to(device)


def mix_uniform_actions(
    actions: torch.Tensor, prob: float, drone: DroneSpec, generator: torch.Generator, action_space: object
) -> torch.Tensor:
    """``actions (B, N, A)`` with each drone's command replaced, with chance ``prob``, by a uniform one (ours).

    Both draws (the coin and the replacement) come from ``generator`` on the CPU.
    """
    b, n, _ = actions.shape
    coin = torch.rand((b, n, 1), generator=generator) < prob
    drawn = uniform_actions((b, n), drone, generator, actions.device).to(actions.dtype)
    return torch.where(coin.to(actions.device), drawn, actions)
