"""The world's tape: what rebuilds a batched world bit for bit on resume.

Every episode of the simulator is a pure function of its seed and its
actions, so instead of the world's private tensors a checkpoint holds each
slot's episode seed and the actions the slot has executed since its last
reset (in a mixed world also the slot's formation and scenario members);
replaying those actions rebuilds the world exactly.
"""

from __future__ import annotations

import torch

from ldectl.sim import World
from ldectl.sim.types import Observation


class WorldTape:
    """The actions (B, T_max, N, A) each slot of ``world`` has flown in its current episode, and how many."""

    def __init__(self, world: World) -> None:
        self.world = world
        b, n, a = world.num_envs, world.num_agents, world.action_dims
        self.history = torch.zeros(b, world.max_steps, n, a, device=world.device, dtype=world.dtype)
        self.episode_steps = torch.zeros(b, dtype=torch.int64, device=world.device)
        self._slots = torch.arange(b, device=world.device)
        self.mixed = bool(getattr(world, "mixed", False))

    def record(self, actions: torch.Tensor) -> None:
        """Tape the actions (B, N, A) about to be flown."""
        self.history[self._slots, self.episode_steps] = actions

    def advance(self) -> None:
        """Every slot has flown one more step."""
        self.episode_steps += 1

    def restart(self, done: torch.Tensor) -> None:
        """The slots where ``done`` (B,) start a new episode."""
        self.episode_steps[done] = 0

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The tape, the slots' seeds, and the world's positions and velocities (to check a rebuild)."""
        state = {
            "world/history": self.history,
            "world/episode_steps": self.episode_steps,
            "world/seeds": self.world.seeds,
            "world/positions": self.world.positions,
            "world/velocities": self.world.velocities,
        }
        if self.mixed:
            state["world/choices"] = self.world.choices
        return state

    def restore(self, tensors: dict[str, torch.Tensor]) -> Observation:
        """Load the tape from checkpoint ``tensors`` and rebuild the world from it; returns the observation.

        Slot i has flown s_i steps of its episode; with T = max s_i, slot i is
        reset at replay step T − s_i and then follows its history, so every
        slot ends where it was (earlier steps of a slot are overwritten by its reset).
        """
        self.history.copy_(tensors["world/history"])
        self.episode_steps.copy_(tensors["world/episode_steps"])
        seeds = tensors["world/seeds"].cpu()
        choices = tensors["world/choices"].cpu() if self.mixed else None
        steps = self.episode_steps
        total = int(steps.max()) if steps.numel() else 0
        start = total - steps
        if choices is None:
            self.world.reset(seeds)
        else:
            self.world.reset(seeds, choices)
        for k in range(total):
            starting = start == k
            if k > 0 and bool(starting.any()):
                self._reset_at(starting, seeds, choices)
            index = k - start
            actions = self.history[self._slots, index.clamp_min(0)]
            actions = actions * (index >= 0).to(actions.dtype)[:, None, None]
            self.world.step(actions)
        fresh = steps == 0
        if total > 0 and bool(fresh.any()):
            self._reset_at(fresh, seeds, choices)
        return self.world.observe()

    def _reset_at(self, mask: torch.Tensor, seeds: torch.Tensor, choices: torch.Tensor | None) -> None:
        picked = mask.cpu()
        if choices is None:
            self.world.reset_at(mask, seeds[picked])
        else:
            self.world.reset_at(mask, seeds[picked], choices[picked])

    def matches(self, tensors: dict[str, torch.Tensor]) -> bool:
        """Whether the rebuilt world's positions and velocities equal the checkpointed ones."""
        return torch.equal(self.world.positions.cpu(), tensors["world/positions"].cpu()) and torch.equal(
            self.world.velocities.cpu(), tensors["world/velocities"].cpu()
        )
