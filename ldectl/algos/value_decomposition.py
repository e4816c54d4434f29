"""The update QMIX, VDN and ROMA share: per-drone utilities, a mixer, double-Q TD(λ) targets, hard target copies.

``ValueDecomposition`` owns the utility network (shared by all drones), the
mixer, their targets and one Adam optimiser over both; the value-based loop
(:mod:`ldectl.training.valuebased`) owns collection, ε and the replay of
sequences. ROMA (:mod:`ldectl.algos.roma`) adds its role losses through the
hooks :meth:`ValueDecomposition.online_utilities` and
:meth:`ValueDecomposition.auxiliary_loss`.

Reward. Every value-decomposition learner learns from one common reward per
environment step: the team's global term once, plus every drone's own terms
summed, r = w_g·r_global + Σ_i (w_c·r_col,i + w_o·r_obs,i + w_b·r_bnd,i + w_t·r_arr,i).
A drone that collides costs the team its whole penalty rather than 1/N of it.
The replay keeps each drone's share of it, r_global·w_g/N + its own terms
(:meth:`ValueDecomposition.rewards_for`), which sums to r; the targets add the
potential-based progress shaping of each drone, F_i = γ(1 − done)·Φ_i(o′) − Φ_i(o),
summed over the drones (``shaping``; zero gains disable it).

Targets. A batch holds S sequences of L consecutive steps of one environment
(:class:`SequenceBatch`). With double Q the next action of each drone is the
online utilities' argmax and its value the target utilities' (pymarl's
``double_q``); the target mixer turns them into v′_t = Q′_tot(s′_t, ·). The
λ-return runs backwards through each sequence (pymarl2's
``build_td_lambda_targets`` on a window instead of a whole episode):

    G_t = r_t + γ·(1 − terminated_t)·[(1 − λ)·v′_t + λ·G_{t+1}]

with G_{t+1} replaced by v′_t at the sequence's last step and wherever the
episode ended at t (a time-limit truncation bootstraps from v′_t, a
termination does not bootstrap at all). λ = 0 is one-step double-Q learning.

Loss: mean over the S·L rows of (Q_tot(s_t, Q_i(o_i, a_i)) − G_t)², then one
Adam step with the gradient norm clipped; every ``target_update_interval``
updates the targets become copies of the online networks (pymarl).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from ldectl.algos.shaping import progress_potential, shaping_enabled
from ldectl.nn.actor import ActionSpace
from ldectl.nn.utilities import GreedyPolicy
from ldectl.sim.state import GlobalState
from ldectl.sim.types import Observation
from ldectl.specs.shaping import ShapingSpec

if TYPE_CHECKING:
    from ldectl.sim.world import StepResult


@dataclass
class SequenceBatch:
    """S sequences of L consecutive steps of one environment each, flattened sequence-major to R = S·L rows.

    - ``obs``, ``next_obs``: :class:`Observation` (R, N, …); ``state``, ``next_state``: :class:`GlobalState` (R, …)
    - ``actions``: (R, N) int64 action indices; ``previous_actions``: (R, N) int64, U where there was none
    - ``rewards``: (R, N) each drone's share of the common reward (they sum to it)
    - ``terminated``: (R,) bool, ended for a reason other than the time limit; ``ended``: (R,) bool, ended at all
    - ``agent_mask``: (R, N) bool, False for padded drones (they change neither targets nor losses)
    """

    obs: Observation
    next_obs: Observation
    state: GlobalState
    next_state: GlobalState
    actions: torch.Tensor
    previous_actions: torch.Tensor
    rewards: torch.Tensor
    terminated: torch.Tensor
    ended: torch.Tensor
    agent_mask: torch.Tensor
    sequence_length: int

    @property
    def num_sequences(self) -> int:
        return self.actions.shape[0] // self.sequence_length


def lambda_returns(
    rewards: torch.Tensor, terminated: torch.Tensor, ended: torch.Tensor, next_values: torch.Tensor, gamma: float, lam: float
) -> torch.Tensor:
    """TD(λ) returns G (S, L) of sequences (see the module docstring); every input (S, L), flags bool."""
    not_terminal = 1.0 - terminated.to(rewards.dtype)
    cut = ended.to(torch.bool)
    returns = torch.empty_like(rewards)
    following = next_values[:, -1]
    for t in range(rewards.shape[1] - 1, -1, -1):
        if t == rewards.shape[1] - 1:
            tail = next_values[:, t]
        else:
            mixed = (1.0 - lam) * next_values[:, t] + lam * following
            tail = torch.where(cut[:, t], next_values[:, t], mixed)
        returns[:, t] = rewards[:, t] + gamma * not_terminal[:, t] * tail
        following = returns[:, t]
    return returns


def greedy_values(online_next: torch.Tensor, target_next: torch.Tensor, double_q: bool) -> torch.Tensor:
    """Each drone's next value (…, N) out of utilities (…, N, U): the target's value of the online argmax
    (double Q), or the target's own maximum."""
    if not double_q:
        return target_next.amax(-1)
    return target_next.gather(-1, online_next.argmax(-1, keepdim=True)).squeeze(-1)


def _target_copy(module: nn.Module) -> nn.Module:
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class ValueDecomposition:
    """Utilities, mixer, their targets, one Adam and the TD(λ) update of QMIX and VDN (ROMA extends it)."""

    def __init__(
        self,
        *,
        kind: str,
        policy: GreedyPolicy,
        mixer: nn.Module,
        gamma: float,
        lr: float,
        td_lambda: float,
        double_q: bool,
        target_update_interval: int,
        max_grad_norm: float | None,
        shaping: ShapingSpec,
        position_scale: float,
        noise_seed: int = 0,
        extra_modules: Mapping[str, nn.Module] | None = None,
    ) -> None:
        self.kind = kind
        self.policy = policy
        self.utility = policy.utilities
        self.mixer = mixer
        self.extra = dict(extra_modules or {})
        self.target_utility = _target_copy(self.utility)
        self.target_mixer = _target_copy(mixer)
        self.gamma, self.td_lambda, self.double_q = gamma, td_lambda, double_q
        self.target_update_interval = target_update_interval
        self.max_grad_norm = max_grad_norm
        self.shaping, self.position_scale = shaping, position_scale
        self.noise_seed = noise_seed
        self.params = [p for m in (self.utility, mixer, *self.extra.values()) for p in m.parameters()]
        self.optimizer = torch.optim.Adam(self.params, lr=lr)
        self.updates = 0

    @property
    def action_space(self) -> ActionSpace:
        return self.policy.action_space

    @property
    def num_actions(self) -> int:
        return int(self.policy.table.shape[0])

    def modules(self) -> dict[str, nn.Module]:
        """Every network by name, targets included."""
        return {"utility": self.utility, "mixer": self.mixer, **self.extra,
                "target_utility": self.target_utility, "target_mixer": self.target_mixer}

    # ------------------------------------------------------------------ acting

    def greedy_actions(self, obs: Observation, generator: torch.Generator | None) -> torch.Tensor:
        """The drones' greedy action indices (B, N) while collecting (ROMA draws roles from ``generator``)."""
        return self.policy.greedy(obs)

    @torch.no_grad()
    def choose(self, obs: Observation, epsilon: float, generator: torch.Generator | None = None) -> torch.Tensor:
        """ε-greedy action indices (B, N): each drone's greedy action, replaced with chance ε by one drawn
        uniformly from all U actions. The coin and the replacement are drawn (on the generator's device)
        whatever ε is, so a run consumes the same random numbers at every ε."""
        greedy = self.greedy_actions(obs, generator)
        if generator is None:
            if epsilon > 0.0:
                raise ValueError("choose: epsilon > 0 needs a torch.Generator")
            return greedy
        shape = tuple(greedy.shape)
        coin = torch.rand(shape, generator=generator, device=generator.device) < epsilon
        drawn = torch.randint(0, self.num_actions, shape, generator=generator, device=generator.device)
        return torch.where(coin.to(greedy.device), drawn.to(greedy.device), greedy)

    def act(self, obs: Observation, noise_std: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
        """Commanded velocities (B, N, A) of :meth:`choose`, with ``noise_std`` read as ε (the learner protocol's
        exploration knob)."""
        return self.policy.velocities(self.choose(obs, noise_std, generator))

    def rewards_for(self, step: StepResult) -> torch.Tensor:
        """Each drone's share (B, N) of the common reward: w_g·r_global/N plus its own terms (module docstring)."""
        shared = step.terms["global"]
        return step.reward - shared + shared / step.reward.shape[-1]

    # ------------------------------------------------------------------ learning

    def learning_rewards(self, batch: SequenceBatch) -> torch.Tensor:
        """The common reward (R,) the targets use: the drones' shares plus their progress shaping, summed."""
        terminated = batch.terminated.to(batch.rewards.dtype)
        rewards = batch.rewards
        if shaping_enabled(self.shaping):
            phi = lambda o: progress_potential(o, self.shaping, self.position_scale)  # noqa: E731
            rewards = rewards + self.gamma * (1.0 - terminated).unsqueeze(-1) * phi(batch.next_obs) - phi(batch.obs)
        return torch.where(batch.agent_mask, rewards, torch.zeros((), dtype=rewards.dtype, device=rewards.device)).sum(-1)

    def update_noise(self) -> torch.Generator:
        """A generator for this update's random draws, from (noise seed, update number): a resumed run draws
        what the uninterrupted one would."""
        return torch.Generator().manual_seed((self.noise_seed * 1_000_003 + self.updates) % 2**63)

    def online_utilities(self, obs: Observation, generator: torch.Generator) -> tuple[torch.Tensor, Any]:
        """Online utilities (R, N, U) with gradient, and whatever :meth:`auxiliary_loss` needs."""
        return self.utility(obs), None

    def online_next_utilities(self, next_obs: Observation, generator: torch.Generator) -> torch.Tensor:
        """Online utilities (R′, N, U) of next observations, without gradient (double Q's argmax)."""
        return self.utility(next_obs)

    def target_next_utilities(self, next_obs: Observation, generator: torch.Generator) -> torch.Tensor:
        """Target utilities (R, N, U) of the next observations, without gradient."""
        return self.target_utility(next_obs)

    def auxiliary_loss(self, batch: SequenceBatch, aux: Any) -> tuple[torch.Tensor | None, dict[str, torch.Tensor]]:
        """A loss added to the TD loss, and its statistics (none for QMIX and VDN)."""
        return None, {}

    def _online_next(self, batch: SequenceBatch, online: torch.Tensor | None, generator: torch.Generator) -> torch.Tensor:
        """Online utilities (R, N, U) of the next observations. Within a sequence o′_t is o_{t+1} unless the
        episode ended at t, so with ``online`` (the utilities of ``batch.obs``, detached) only the sequences'
        last steps and the episode ends need a pass of their own, as pymarl reuses its online ``mac_out``."""
        if online is None:
            return self.online_next_utilities(batch.next_obs, generator)
        s, length = batch.num_sequences, batch.sequence_length
        fresh = batch.ended.view(s, length).clone()
        fresh[:, -1] = True
        fresh = fresh.reshape(-1)
        shifted = torch.cat([online.view(s, length, *online.shape[1:])[:, 1:], online.new_zeros(s, 1, *online.shape[1:])], 1)
        result = shifted.reshape(online.shape).clone()
        rows = fresh.nonzero().squeeze(-1)
        result[rows] = self.online_next_utilities(batch.next_obs.map(lambda t: t[rows]), generator)
        return result

    @torch.no_grad()
    def targets(
        self, batch: SequenceBatch, generator: torch.Generator | None = None, online: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The TD(λ) targets G (R,) of ``batch`` (module docstring); ``online``: the online utilities of
        ``batch.obs`` when already computed (see :meth:`_online_next`)."""
        generator = generator or self.update_noise()
        target_next = self.target_next_utilities(batch.next_obs, generator)
        online_next = self._online_next(batch, online, generator) if self.double_q else target_next
        next_q = greedy_values(online_next, target_next, self.double_q)
        next_values = self.target_mixer(next_q, batch.next_state, batch.agent_mask)
        s, length = batch.num_sequences, batch.sequence_length
        returns = lambda_returns(
            self.learning_rewards(batch).view(s, length), batch.terminated.view(s, length), batch.ended.view(s, length),
            next_values.view(s, length), self.gamma, self.td_lambda,
        )
        return returns.reshape(-1)

    def update(self, batch: SequenceBatch) -> dict[str, float]:
        """One Adam step on the TD(λ) loss (plus any auxiliary loss), then the hard target copy when due."""
        generator = self.update_noise()
        utilities, aux = self.online_utilities(batch.obs, generator)
        targets = self.targets(batch, generator, utilities.detach())
        chosen = utilities.gather(-1, batch.actions.unsqueeze(-1)).squeeze(-1)
        q_tot = self.mixer(chosen, batch.state, batch.agent_mask)
        td_loss = (q_tot - targets).square().mean()
        extra, stats = self.auxiliary_loss(batch, aux)
        loss = td_loss if extra is None else td_loss + extra
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        limit = self.max_grad_norm if self.max_grad_norm is not None else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, limit)
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.target_update_interval == 0:
            self.copy_targets()
        stats = {"loss": loss, "td_loss": td_loss, "q_tot": q_tot.mean(), "target_mean": targets.mean(),
                 "grad_norm": grad_norm, **stats}
        values = torch.stack([v.detach().float() for v in stats.values()]).tolist()  # one device sync
        return dict(zip(stats, values, strict=True))

    @torch.no_grad()
    def copy_targets(self) -> None:
        """Target utilities and mixer ← the online ones (pymarl's hard update)."""
        self.target_utility.load_state_dict(self.utility.state_dict())
        self.target_mixer.load_state_dict(self.mixer.state_dict())

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        """``modules`` (every network, targets included), ``optimizer`` (Adam's state), ``updates``, ``noise_seed``."""
        return {
            "modules": {name: {k: v.detach().clone() for k, v in m.state_dict().items()} for name, m in self.modules().items()},
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "updates": self.updates,
            "noise_seed": self.noise_seed,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (from this kind of learner, with the same spec)."""
        modules = self.modules()
        if set(state.get("modules", {})) != set(modules) or "optimizer" not in state:
            raise ValueError(f"state holds networks {sorted(state.get('modules', {}))}; a {self.kind} learner has {sorted(modules)}")
        for name, module in modules.items():
            try:
                module.load_state_dict(state["modules"][name], strict=True)
            except RuntimeError as exc:
                raise ValueError(f"state of {name} does not fit this {self.kind} learner: {exc}") from exc
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state.get("updates", 0))
        self.noise_seed = int(state.get("noise_seed", self.noise_seed))
