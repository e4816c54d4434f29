"""What every learner is to the trainers: the :class:`Learner` protocol and its input, :class:`Batch`.

A learner owns its networks, their optimisers and its update; a training
loop owns collection, schedules, replay and the run's lifecycle (see
:mod:`ldectl.training`). The loop talks to a learner only through this
protocol and never reads an algorithm's own spec fields: whatever a learner
decides about its inputs (which reward it learns from, say) it answers
through a method here.

State. :meth:`Learner.state_dict` is one nested mapping (networks' state
dicts, optimisers' state dicts, counters) of tensors and plain values; the
store flattens it into named tensors plus a JSON skeleton
(:func:`ldectl.store.state_tensors.split_state`) and rebuilds it exactly, the
one serialisation mechanism of checkpoints. :attr:`Learner.policy` is what an
evaluation flies, and its ``state_dict`` is all a checkpoint needs for that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import torch
from torch import nn

from ldectl.sim.types import Observation

if TYPE_CHECKING:
    from ldectl.nn.actor import ActionSpace
    from ldectl.sim.world import StepResult


@dataclass
class Batch:
    """A minibatch of S transitions (a group's batch has a leading member dimension G on every tensor).

    - ``obs``, ``next_obs``: :class:`Observation` with leading shape (S, N)
    - ``actions``:     (S, N, A) executed commands in m/s
    - ``rewards``:     (S, N) per-drone rewards r_i
    - ``team_reward``: (S,) the team reward of the global critic
    - ``terminated``:  (S,) bool, True when the episode ended for a reason other than the time limit
    - ``agent_mask``:  (S, N) bool, the real drones of a padded world's transitions; None: every drone is real
    """

    obs: Observation
    actions: torch.Tensor
    rewards: torch.Tensor
    team_reward: torch.Tensor
    next_obs: Observation
    terminated: torch.Tensor
    agent_mask: torch.Tensor | None = None

    def with_members(self) -> Batch:
        """This batch as the batch of a group of one: every tensor with a leading member dimension of 1 (views)."""
        return Batch(obs=self.obs.map(lambda t: t.unsqueeze(0)), actions=self.actions.unsqueeze(0),
                     rewards=self.rewards.unsqueeze(0), team_reward=self.team_reward.unsqueeze(0),
                     next_obs=self.next_obs.map(lambda t: t.unsqueeze(0)), terminated=self.terminated.unsqueeze(0),
                     agent_mask=self.agent_mask.unsqueeze(0) if self.agent_mask is not None else None)

    @staticmethod
    def stack(batches: Sequence[Batch]) -> Batch:
        """G members' batches (each of S transitions) as one batch with the member dimension first: (G, S, …)."""
        def obs(field: str) -> Observation:
            parts = [getattr(b, field).tensors() for b in batches]
            return Observation(**{name: torch.stack([p[name] for p in parts]) for name in parts[0]})

        return Batch(obs=obs("obs"), actions=torch.stack([b.actions for b in batches]),
                     rewards=torch.stack([b.rewards for b in batches]),
                     team_reward=torch.stack([b.team_reward for b in batches]), next_obs=obs("next_obs"),
                     terminated=torch.stack([b.terminated for b in batches]),
                     agent_mask=None if batches[0].agent_mask is None else torch.stack([b.agent_mask for b in batches]))


class Learner(Protocol):
    """The interface every learner implements (one per ``algorithm.kind``)."""

    kind: str
    policy: nn.Module  # Observation (B, N, ...) -> actions (B, N, A) in m/s, without exploration

    @property
    def action_space(self) -> ActionSpace: ...

    def act(self, obs: Observation, noise_std: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (B, N, A): the policy's, plus exploration when ``noise_std`` > 0 (drawn from ``generator``)."""
        ...

    def rewards_for(self, step: StepResult) -> torch.Tensor:
        """The per-drone rewards (B, N) this learner learns from, out of one world step's rewards."""
        ...

    def update(self, batch: Batch) -> dict[str, float]:
        """One update from ``batch``; returns scalar statistics for the log."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything an exact resume needs, as one nested mapping (copies)."""
        ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (same kind and spec); ValueError if it does not fit."""
        ...
