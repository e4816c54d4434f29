"""What the on-policy loop hands its learners: a :class:`Rollout`, the :class:`OnPolicyLearner` protocol, and
the return estimators they share (GAE(λ), and TD(λ) targets as GAE plus the values).

Time limits. An episode that ends at T_max is *truncated*, not terminated:
its last transition bootstraps from the value of the state it reached. The
world observes a finished environment's reset state only after the loop
resets it, so the rollout keeps the observation each truncated episode
ended in (``final_obs``) and the estimators take their next values there,
while the advantage recursion stops at every episode end, terminated or not.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import torch
from torch import nn

from ldectl.sim.types import Observation

if TYPE_CHECKING:
    from ldectl.nn.actor import ActionSpace
    from ldectl.sim.world import StepResult


@dataclass
class Rollout:
    """T batched steps of B environments of N drones, as collected.

    - ``obs``: :class:`Observation` with leading shape (T·B, N): step t of env b at row t·B + b
    - ``data``: what the learner's :meth:`OnPolicyLearner.collect` returned at each step, stacked to (T, B, …)
    - ``rewards`` (T, B, N): the learner's learning rewards
    - ``terminated`` (T, B) bool: the episode ended with this step for a reason other than the time limit
    - ``done`` (T, B) bool: the episode ended with this step (terminated or truncated)
    - ``final_obs``: :class:`Observation` (K, N) where each of the K truncated episodes ended
    - ``final_index`` (K,) int64: the row t·B + b of each of them
    - ``last_obs``: :class:`Observation` (B, N), the state after the rollout (the next one starts there)
    """

    obs: Observation
    data: dict[str, torch.Tensor]
    rewards: torch.Tensor
    terminated: torch.Tensor
    done: torch.Tensor
    final_obs: Observation
    final_index: torch.Tensor
    last_obs: Observation

    @property
    def steps(self) -> int:
        return int(self.done.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.done.shape[1])


class OnPolicyLearner(Protocol):
    """What the on-policy loop asks of a learner (MAPPO, IPPO, TarMAC, COMA)."""

    kind: str
    policy: nn.Module  # Observation (B, N, ...) -> commands (B, N, A) in m/s, without exploration
    updates: int  # gradient steps so far

    @property
    def action_space(self) -> ActionSpace: ...

    def collect(self, obs: Observation, generator: torch.Generator, frames: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Commands (B, N, A) in m/s to fly from ``obs`` (drawn from ``generator``), and the tensors (B, …) the
        update will need of this step; ``frames`` is the loop's frame count (for exploration schedules)."""
        ...

    def learning_rewards(self, obs: Observation, step: StepResult) -> torch.Tensor:
        """The per-drone rewards (B, N) this learner learns from for the step from ``obs``
        (``step.obs`` is the state the step reached, before any reset)."""
        ...

    def exploration(self, frames: int) -> dict[str, float]:
        """Fields of a ``train`` record that describe the learner's exploration after ``frames`` frames."""
        ...

    def update(self, rollout: Rollout, generator: torch.Generator) -> dict[str, float]:
        """Learn from one rollout (minibatch order drawn from ``generator``); returns mean statistics."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...


def next_values(
    values: torch.Tensor, last: torch.Tensor, final: torch.Tensor, final_index: torch.Tensor, done: torch.Tensor
) -> torch.Tensor:
    """The value of the state each transition reached, (T, B, …).

    ``values`` (T, B, …) of the states acted in, ``last`` (B, …) of the state
    after the rollout, ``final`` (K, …) of the states the truncated episodes
    ended in, at rows ``final_index`` of the flattened (T·B). A step that
    ended its episode otherwise (terminated) gets 0: its next value is never read.
    """
    t, b = done.shape
    following = torch.cat([values[1:], last.unsqueeze(0)], dim=0)
    pad = (slice(None), slice(None)) + (None,) * (values.dim() - 2)
    following = torch.where(done[pad], torch.zeros((), dtype=values.dtype, device=values.device), following)
    flat = following.reshape(t * b, *values.shape[2:]).clone()
    flat[final_index] = final.to(flat.dtype)
    return flat.view_as(values)


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_value: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    *,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """Generalised advantage estimates (Schulman et al., 2016), (T, B, …).

    δ_t = r_t + γ·(1 − terminated_t)·V′_t − V_t and
    A_t = δ_t + γλ·(1 − done_t)·A_{t+1}, with V′ from :func:`next_values`
    and A_T = 0 after the rollout: a truncated step bootstraps from the state
    its episode ended in, and no estimate reaches across an episode end.
    ``terminated`` and ``done`` are (T, B); the other tensors (T, B) or (T, B, N).
    """
    pad = (slice(None),) * 2 + (None,) * (rewards.dim() - 2)
    live = 1.0 - terminated[pad].to(rewards.dtype)
    carry = 1.0 - done[pad].to(rewards.dtype)
    delta = rewards + gamma * live * next_value - values
    advantages = torch.empty_like(delta)
    running = torch.zeros_like(delta[0])
    for step in range(delta.shape[0] - 1, -1, -1):
        running = delta[step] + (gamma * lam) * carry[step] * running
        advantages[step] = running
    return advantages


def lambda_returns(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_value: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    *,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """TD(λ) targets G_t = r_t + γ(1 − terminated_t)·[(1 − λ)·V′_t + λ·G_{t+1}], G cut to V′ at episode ends
    and after the rollout: exactly :func:`gae` + ``values`` whenever ``values[t + 1]`` is ``next_value[t]``
    within an episode (as it is for values of the states, or of the actions, actually taken)."""
    return gae(rewards, values, next_value, terminated, done, gamma=gamma, lam=lam) + values
