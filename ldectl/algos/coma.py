"""COMA: counterfactual multi-agent policy gradients (Foerster et al., AAAI 2018), after PyMARL and EPyMARL.

Actions. Every drone flies the shared discrete velocity set
(:class:`~ldectl.nn.discrete.VelocityTable`, 53 commands by default): a
categorical actor, mixed during training with the uniform policy,
π_ε = (1 − ε)·π + ε/U, ε falling linearly from ``epsilon_start`` to
``epsilon_end`` over ``epsilon_anneal_frames`` frames (PM's schedule). An
evaluation flies the greedy command (argmax of π, no ε).

Reward. One common reward for the whole swarm (docs/learners.md): the team's
global term w_g·r_global once plus every drone's own collision, obstacle,
boundary and arrival terms summed over the drones (so a collision counts in
full, not at 1/N), plus the drones' progress shaping summed when it is on.

Critic (:class:`~ldectl.nn.values.CounterfactualCritic`). One pass gives
Q_i(s, (u_−i, u)) for every action u of every drone i with the others'
actions fixed. It learns TD(λ) targets of the target critic Q′:
G_t = r_t + γ(1 − terminated)·[(1 − λ)·Q′(s_{t+1}, u_{t+1}) + λ·G_{t+1}], in
the units of a running return normaliser (EPM's ``standardise_returns``). A
time-limit end is not terminal: its next value, and the value after the
rollout, is the target critic's expectation under the behaviour policy,
V′_i(s) = Σ_u π_ε(u|o_i)·Q′_i(s, (u_−i, u)) with u_−i drawn from π_ε.
The target critic is a hard copy every ``target_update_interval`` critic steps.

Actor. The counterfactual advantage
A_i = Q_i(s, u) − Σ_u′ π_ε(u′|o_i)·Q_i(s, (u_−i, u′)), from the critic just
trained, in normalised units (EPM) and, with ``advantage_norm`` (ours),
standardised over the minibatch; the loss
−mean(A_i·log π_ε(u_i|o_i)) − c_H·H(π_ε), one step per minibatch in a single
pass: the policy gradient is on-policy, so it never reuses a rollout.
"""

from __future__ import annotations

import copy
import math
from typing import TYPE_CHECKING

import torch

from ldectl.algos.onpolicy import OnPolicyBase, build_actor_body, build_encoder, gradient_step, minibatches
from ldectl.algos.rollout import Rollout, lambda_returns, next_values
from ldectl.algos.shaping import progress_shaping, shaping_enabled
from ldectl.errors import SpecError
from ldectl.nn.actor import ActionSpace
from ldectl.nn.critics import NEIGHBOUR_REACH, Lookahead
from ldectl.nn.discrete import VelocityTable
from ldectl.nn.policy_heads import CategoricalPolicy
from ldectl.nn.seeding import seeded
from ldectl.nn.values import CounterfactualCritic, ValueNorm
from ldectl.sim.types import Observation
from ldectl.specs.actions import DiscreteVelocitySpec
from ldectl.specs.onpolicy import ComaSpec
from ldectl.specs.scenario import REWARD_TERMS, DroneSpec, ObservationSpec

if TYPE_CHECKING:
    from ldectl.sim.world import StepResult


def mixed_log_probs(logits: torch.Tensor, epsilon: torch.Tensor | float) -> torch.Tensor:
    """log π_ε (…, U) of π_ε = (1 − ε)·softmax(logits) + ε/U, stable for any ε in [0, 1] (``epsilon`` (…) or a float)."""
    u = logits.shape[-1]
    eps = torch.as_tensor(epsilon, dtype=logits.dtype, device=logits.device)
    while eps.dim() < logits.dim():
        eps = eps.unsqueeze(-1)
    own = torch.log1p(-eps) + torch.log_softmax(logits, dim=-1)
    return torch.logaddexp(own, torch.log(eps / u).expand_as(own))


def sample_categorical(log_probs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One index (…) per row of ``log_probs`` (…, U), drawn on the generator's device."""
    probs = log_probs.exp().reshape(-1, log_probs.shape[-1]).to(generator.device, torch.float64)
    drawn = torch.multinomial(probs, 1, generator=generator).reshape(log_probs.shape[:-1])
    return drawn.to(log_probs.device)


def common_reward(step: StepResult) -> torch.Tensor:
    """The swarm's common reward (B,): w_g·r_global once (the ``global`` term is the same for every drone) plus
    the other terms summed over the drones."""
    total = step.terms["global"].mean(-1)
    for name in REWARD_TERMS:
        if name != "global":
            total = total + step.terms[name].sum(-1)
    return total


class ComaLearner(OnPolicyBase):
    """A categorical actor, a counterfactual critic and its target copy, two Adams and the return normaliser."""

    def __init__(self, *, spec: ComaSpec, policy: CategoricalPolicy, critic: CounterfactualCritic, position_scale: float) -> None:
        self.kind = spec.kind
        self.spec = spec
        self.policy = policy
        self.critic = critic
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        self.value_norm = ValueNorm(spec.value_norm_beta, enabled=spec.value_norm).to(next(critic.parameters()).device)
        self.position_scale = position_scale
        self.networks = {"policy": policy, "critic": critic, "target_critic": self.target_critic, "value_norm": self.value_norm}
        self.optimizers = {
            "actor": torch.optim.Adam(policy.parameters(), lr=spec.lr_actor, eps=spec.adam_eps),
            "critic": torch.optim.Adam(critic.parameters(), lr=spec.lr_critic, eps=spec.adam_eps),
        }
        self.updates = 0
        self.critic_steps = 0

    def counters(self) -> dict[str, int]:
        return {"updates": self.updates, "critic_steps": self.critic_steps}

    def load_counters(self, counters: dict[str, int]) -> None:  # type: ignore[override]
        super().load_counters(counters)
        self.critic_steps = int(counters.get("critic_steps", 0))

    def epsilon(self, frames: int) -> float:
        """ε after ``frames`` frames: linear from ``epsilon_start`` to ``epsilon_end``, then constant."""
        s = self.spec
        progress = min(max(frames, 0) / s.epsilon_anneal_frames, 1.0)
        return s.epsilon_start + (s.epsilon_end - s.epsilon_start) * progress

    # ------------------------------------------------------------------ collecting

    @torch.no_grad()
    def collect(self, obs: Observation, generator: torch.Generator, frames: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Indices drawn from π_ε; stores the ``action`` indices (B, N) and each environment's ``epsilon`` (B,)."""
        eps = self.epsilon(frames)
        index = sample_categorical(mixed_log_probs(self.policy.logits(obs), eps), generator)
        b = index.shape[0]
        return self.policy.commands(index), {"action": index, "epsilon": torch.full((b,), eps, device=index.device)}

    @torch.no_grad()
    def learning_rewards(self, obs: Observation, step: StepResult) -> torch.Tensor:
        """The common reward (plus the summed shaping) repeated for every drone: (B, N)."""
        reward = common_reward(step)
        if shaping_enabled(self.spec.shaping):
            terminated = step.done & ~step.truncated
            reward = reward + progress_shaping(obs, step.obs, terminated, self.spec.shaping, gamma=self.spec.gamma,
                                               position_scale=self.position_scale).sum(-1)
        return reward.unsqueeze(-1).expand_as(step.reward).contiguous()

    def exploration(self, frames: int) -> dict[str, float]:
        return {"epsilon": self.epsilon(frames)}

    # ------------------------------------------------------------------ learning

    @torch.no_grad()
    def expected_value(self, obs: Observation, epsilon: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """V′_i(s) = Σ_u π_ε(u|o_i)·Q′_i(s, (u_−i, u)), the others' actions u_−i drawn from π_ε: (S, N) in reward units."""
        log_probs = mixed_log_probs(self.policy.logits(obs), epsilon)
        drawn = sample_categorical(log_probs, generator)
        q = self.value_norm.denormalize(self.target_critic(obs, drawn))
        return (log_probs.exp() * q).sum(-1)

    @torch.no_grad()
    def targets(self, rollout: Rollout, generator: torch.Generator) -> torch.Tensor:
        """TD(λ) targets (T, B, N) of the target critic, in reward units."""
        t, b = rollout.done.shape
        actions, epsilon = rollout.data["action"], rollout.data["epsilon"]
        q = self.value_norm.denormalize(self.target_critic(rollout.obs, actions.reshape(t * b, -1)))
        taken = q.gather(-1, actions.reshape(t * b, -1, 1)).squeeze(-1).view(t, b, -1)
        last = self.expected_value(rollout.last_obs, epsilon[-1], generator)
        if rollout.final_index.numel():
            final = self.expected_value(rollout.final_obs, epsilon.reshape(-1)[rollout.final_index], generator)
        else:
            final = taken.new_zeros((0, taken.shape[-1]))
        following = next_values(taken, last, final, rollout.final_index, rollout.done)
        return lambda_returns(rollout.rewards, taken, following, rollout.terminated, rollout.done,
                              gamma=self.spec.gamma, lam=self.spec.td_lambda)

    def update(self, rollout: Rollout, generator: torch.Generator) -> dict[str, float]:
        """Critic passes on the TD(λ) targets, then one pass of counterfactual actor steps; mean statistics."""
        s = self.spec
        targets = self.targets(rollout, generator)
        t, b = rollout.done.shape
        actions = rollout.data["action"].reshape(t * b, -1)
        epsilon = rollout.data["epsilon"].reshape(t * b)
        targets = targets.reshape(t * b, -1)
        totals: dict[str, float] = {}

        def add(stats: dict[str, float]) -> None:
            for key, value in stats.items():
                totals[key] = totals.get(key, 0.0) + value

        # update critic
        critic_passes = 0
        for _ in range(s.critic_epochs):
            for index in minibatches(t * b, s.minibatches, generator, actions.device):
                obs = rollout.obs.map(lambda x, i=index: x[i])
                self.value_norm.update(targets[index])
                goal = self.value_norm.normalize(targets[index])
                q = self.critic(obs, actions[index])
                q_taken = q.gather(-1, actions[index].unsqueeze(-1)).squeeze(-1)
                loss = (q_taken - goal).square().mean()
                norm = gradient_step(self.optimizers["critic"], loss, s.max_grad_norm)
                self.critic_steps += 1
                self.updates += 1
                if self.critic_steps % s.target_update_interval == 0:
                    self.target_critic.load_state_dict(self.critic.state_dict())
                add({"critic_loss": float(loss.detach()), "critic_grad_norm": norm, "q_taken": float(q_taken.detach().mean())})
                critic_passes += 1
        critic_stats = {key: value / critic_passes for key, value in totals.items()}
        totals.clear()

        # update actor
        actor_passes = 0
        for index in minibatches(t * b, s.minibatches, generator, actions.device):
            obs = rollout.obs.map(lambda x, i=index: x[i])
            taken = actions[index].unsqueeze(-1)
            with torch.no_grad():
                q = self.critic(obs, actions[index])  # normalised units: advantages in return std
            log_probs = mixed_log_probs(self.policy.logits(obs), epsilon[index].unsqueeze(-1))
            probs = log_probs.exp()
            baseline = (probs.detach() * q).sum(-1)
            advantage = q.gather(-1, taken).squeeze(-1) - baseline
            if s.advantage_norm:
                advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-5)
            entropy = -(probs * log_probs).sum(-1).mean()
            policy_loss = -(advantage * log_probs.gather(-1, taken).squeeze(-1)).mean()
            norm = gradient_step(self.optimizers["actor"], policy_loss - s.entropy_coef * entropy, s.max_grad_norm)
            self.updates += 1
            add({"policy_loss": float(policy_loss.detach()), "entropy": float(entropy.detach()), "actor_grad_norm": norm,
                 "advantage_abs": float(advantage.abs().mean()), "pi_max": float(probs.detach().max(-1).values.mean())})
            actor_passes += 1
        return critic_stats | {key: value / actor_passes for key, value in totals.items()}


# ---------------------------------------------------------------------- building


def velocity_rows(actions: DiscreteVelocitySpec, drone: DroneSpec) -> torch.Tensor:
    """The commands (U, A) of the discrete velocity set.

    Only the rows: whether the slowest speed can stop inside the arrival ball
    depends on the scenario's dt and ε, which a policy builder is not given;
    :func:`check_velocity_set` checks it against the scenario a run trains on.
    """
    return check_velocity_set(actions, drone, dt=0.0, arrival_radius=math.inf).table


def check_velocity_set(actions: DiscreteVelocitySpec, drone: DroneSpec, *, dt: float, arrival_radius: float) -> VelocityTable:
    """The velocity table; SpecError when it exceeds v_max or cannot stop a drone inside the arrival ball."""
    try:
        return VelocityTable(actions, drone, dt=dt, arrival_radius=arrival_radius)
    except ValueError as exc:
        raise SpecError("algorithm.actions", str(exc), "change algorithm.actions.speeds") from None


def build_coma_policy(
    spec: ComaSpec, drone: DroneSpec, observation: ObservationSpec, device: torch.device | str = "cpu"
) -> CategoricalPolicy:
    """A fresh categorical actor over the spec's velocity set; an evaluation loads a checkpoint into it."""
    body = build_actor_body(spec, observation)
    return CategoricalPolicy(body, velocity_rows(spec.actions, drone), ActionSpace.from_drone(drone)).to(device)


def build_coma(
    spec: ComaSpec,
    drone: DroneSpec,
    observation: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float,
) -> ComaLearner:
    """The COMA learner of ``spec`` for any ``num_agents``; initial weights from ``seed`` as in :func:`build_ppo`."""
    if num_agents < 1:
        raise ValueError(f"num_agents {num_agents} must be at least 1")
    with seeded(seed):
        policy = build_coma_policy(spec, drone, observation)
        lookahead = Lookahead(
            parts=tuple(spec.critic_lookahead), dt=dt, position_scale=observation.position_scale,
            velocity_scale=observation.velocity_scale, fine_gain=spec.slot_fine_gain,
            reach=NEIGHBOUR_REACH * drone.safe_distance,
        )
        critic = CounterfactualCritic(
            build_encoder(spec, observation, spec.critic_encoder), spec.embed_dim, policy.table, spec.critic_hidden,
            lookahead=lookahead, action_scale=drone.v_max,
        )
    return ComaLearner(spec=spec, policy=policy.to(device), critic=critic.to(device), position_scale=observation.position_scale)
