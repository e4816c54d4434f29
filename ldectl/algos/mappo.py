"""MAPPO and IPPO: the clipped-surrogate update of marlbenchmark/on-policy (Yu et al., NeurIPS 2022), also
TarMAC's trainer (:mod:`ldectl.algos.tarmac`).

Networks. One stochastic actor shared by every drone
(:class:`~ldectl.nn.policy_heads.GaussianPolicy`: encoder → MLP → a Gaussian
squashed into the speed ball) and a value of its own encoder: MAPPO's
centralised V_i(s) over every drone of the environment
(:class:`~ldectl.nn.values.CentralValue`), IPPO's local V_i(o_i).

Rewards. Each drone learns from its own reward (``learning_reward``): by
default the world's credit reward (its own share of the global term plus its
own collision, obstacle, boundary and arrival terms), or the task's r_i (docs/task.md#reward; the
team's shared global term plus the same per-drone terms); either plus the
optional progress shaping. Values and advantages are per drone.

Update, per rollout (OP's ``R_MAPPO.train``):
- values read through the value normaliser; GAE(λ) advantages with
  truncations bootstrapped (:func:`~ldectl.algos.rollout.gae`); returns =
  advantages + values; advantages standardised over the rollout;
- ``epochs`` passes, each over ``minibatches`` random splits of the T·B
  environment steps (whole swarms, so the centralised value sees each swarm);
- per minibatch, actor: ratio ρ = exp(log π(u) − log π_old(u)) on the stored
  pre-squash samples u, loss −mean min(ρA, clip(ρ, 1 ± ε)A) − c_H·H;
  critic: the normaliser takes the minibatch's returns, loss
  mean max(huber(Ĝ − V), huber(Ĝ − V_clip)), V_clip = V_old + clip(V − V_old, ±ε),
  Ĝ the normalised return; each optimiser steps with its own norm clip.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import nn

from ldectl.algos.onpolicy import OnPolicyBase, build_actor_body, build_encoder, gradient_step, minibatches
from ldectl.algos.rollout import Rollout, gae, next_values
from ldectl.algos.shaping import progress_shaping, shaping_enabled
from ldectl.nn.actor import ActionSpace
from ldectl.nn.policy_heads import GaussianPolicy, gaussian_entropy, gaussian_log_prob, sample_gaussian
from ldectl.nn.seeding import seeded
from ldectl.nn.values import CentralValue, LocalValue, ValueNorm
from ldectl.sim.types import Observation
from ldectl.specs.onpolicy import IppoSpec, _PpoSpec
from ldectl.specs.scenario import DroneSpec, ObservationSpec

if TYPE_CHECKING:
    from ldectl.sim.world import StepResult


class PpoLearner(OnPolicyBase):
    """A Gaussian actor, a value network, their Adam optimisers and the value normaliser."""

    def __init__(self, *, spec: _PpoSpec, policy: GaussianPolicy, value: nn.Module, position_scale: float) -> None:
        self.kind = spec.kind
        self.spec = spec
        self.policy = policy
        self.value = value
        self.value_norm = ValueNorm(spec.value_norm_beta, enabled=spec.value_norm).to(next(value.parameters()).device)
        self.position_scale = position_scale
        self.networks = {"policy": policy, "value": value, "value_norm": self.value_norm}
        self.optimizers = {
            "actor": torch.optim.Adam(policy.parameters(), lr=spec.lr_actor, eps=spec.adam_eps),
            "critic": torch.optim.Adam(value.parameters(), lr=spec.lr_critic, eps=spec.adam_eps),
        }
        self.updates = 0

    # ------------------------------------------------------------------ collecting

    @torch.no_grad()
    def collect(self, obs: Observation, generator: torch.Generator, frames: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Squashed samples to fly; stores the pre-squash ``sample`` (B, N, A), its ``log_prob`` (B, N) and the
        critic's (normalised) ``value`` (B, N)."""
        mean, log_std = self.policy.distribution(obs)
        sample, log_prob = sample_gaussian(mean, log_std, generator)
        commands = self.action_space.squash(sample)
        return commands, {"sample": sample, "log_prob": log_prob, "value": self.value(obs)}

    @torch.no_grad()
    def learning_rewards(self, obs: Observation, step: StepResult) -> torch.Tensor:
        """Per-drone learning rewards (B, N): the credit reward (``own``) or the task's r_i, plus the shaping."""
        rewards = step.credit_reward if self.spec.learning_reward == "own" else step.reward
        if shaping_enabled(self.spec.shaping):
            terminated = step.done & ~step.truncated
            rewards = rewards + progress_shaping(obs, step.obs, terminated, self.spec.shaping,
                                                 gamma=self.spec.gamma, position_scale=self.position_scale)
        return rewards

    def exploration(self, frames: int) -> dict[str, float]:
        """The Gaussian's mean std before the squash (a fraction of the squash's unit)."""
        return {"action_std": float(self.policy.log_std.detach().exp().mean())}

    # ------------------------------------------------------------------ learning

    @torch.no_grad()
    def advantages(self, rollout: Rollout) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE advantages and returns (T, B, N) in reward units, before any standardisation."""
        values = self.value_norm.denormalize(rollout.data["value"])
        last = self.value_norm.denormalize(self.value(rollout.last_obs))
        if rollout.final_index.numel():
            final = self.value_norm.denormalize(self.value(rollout.final_obs))
        else:
            final = values.new_zeros((0, values.shape[-1]))
        following = next_values(values, last, final, rollout.final_index, rollout.done)
        advantages = gae(rollout.rewards, values, following, rollout.terminated, rollout.done,
                         gamma=self.spec.gamma, lam=self.spec.gae_lambda)
        return advantages, advantages + values

    def update(self, rollout: Rollout, generator: torch.Generator) -> dict[str, float]:
        """``epochs`` × ``minibatches`` clipped-surrogate and clipped-value steps on one rollout; mean statistics."""
        s = self.spec
        advantages, returns = self.advantages(rollout)
        if s.advantage_norm:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-5)
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731  (T, B, …) → (T·B, …)
        samples, old_log_probs, old_values = flat(rollout.data["sample"]), flat(rollout.data["log_prob"]), flat(rollout.data["value"])
        advantages, returns = flat(advantages), flat(returns)
        totals: dict[str, float] = {}
        count = 0
        for _ in range(s.epochs):
            for index in minibatches(samples.shape[0], s.minibatches, generator, samples.device):
                obs = rollout.obs.map(lambda x, i=index: x[i])
                stats = self._minibatch_step(obs, samples[index], old_log_probs[index], old_values[index],
                                             advantages[index], returns[index])
                for key, value in stats.items():
                    totals[key] = totals.get(key, 0.0) + value
                count += 1
        return {key: value / count for key, value in totals.items()}

    def _minibatch_step(
        self,
        obs: Observation,
        samples: torch.Tensor,
        old_log_probs: torch.Tensor,
        old_values: torch.Tensor,
        advantages: torch.Tensor,
        returns: torch.Tensor,
    ) -> dict[str, float]:
        s = self.spec
        # update actor
        mean, log_std = self.policy.distribution(obs)
        log_probs = gaussian_log_prob(samples, mean, log_std)
        ratio = torch.exp(log_probs - old_log_probs)
        surrogate = torch.min(ratio * advantages, ratio.clamp(1.0 - s.clip, 1.0 + s.clip) * advantages)
        policy_loss = -surrogate.mean()
        entropy = gaussian_entropy(log_std)
        actor_grad_norm = gradient_step(self.optimizers["actor"], policy_loss - s.entropy_coef * entropy, s.max_grad_norm)

        # update critic
        self.value_norm.update(returns)
        target = self.value_norm.normalize(returns)
        values = self.value(obs)
        loss = F.huber_loss(values, target, reduction="none", delta=s.huber_delta)
        if s.clipped_value_loss:
            clipped = old_values + (values - old_values).clamp(-s.clip, s.clip)
            loss = torch.max(loss, F.huber_loss(clipped, target, reduction="none", delta=s.huber_delta))
        value_loss = loss.mean()
        critic_grad_norm = gradient_step(self.optimizers["critic"], s.value_loss_coef * value_loss, s.max_grad_norm)
        self.updates += 1

        with torch.no_grad():
            log_ratio = log_probs - old_log_probs
            stats = torch.stack([
                policy_loss, value_loss, entropy, ratio.mean(), ((ratio - 1.0).abs() > s.clip).float().mean(),
                ((ratio - 1.0) - log_ratio).mean(), values.mean(),
            ]).tolist()
        keys = ("policy_loss", "value_loss", "entropy", "ratio", "clip_fraction", "approx_kl", "value")
        return dict(zip(keys, stats, strict=True)) | {"actor_grad_norm": actor_grad_norm, "critic_grad_norm": critic_grad_norm}


# ---------------------------------------------------------------------- building


def build_gaussian_policy(
    spec: _PpoSpec, drone: DroneSpec, observation: ObservationSpec, device: torch.device | str = "cpu"
) -> GaussianPolicy:
    """A fresh actor of the spec's shape (with messages for TarMAC); an evaluation loads a checkpoint's
    ``policy`` state into it."""
    body = build_actor_body(spec, observation)
    return GaussianPolicy(body, ActionSpace.from_drone(drone), spec.log_std_init).to(device)


def build_ppo(
    spec: _PpoSpec,
    drone: DroneSpec,
    observation: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float,
) -> PpoLearner:
    """The MAPPO, IPPO or TarMAC learner of ``spec``; any ``num_agents`` (the value pools over the drones).

    With ``seed`` the initial weights come from ``torch.manual_seed(seed)`` without touching the global RNG.
    """
    if num_agents < 1:
        raise ValueError(f"num_agents {num_agents} must be at least 1")
    with seeded(seed):
        policy = build_gaussian_policy(spec, drone, observation)
        encoder = build_encoder(spec, observation, spec.critic_encoder)
        value_class: Any = LocalValue if isinstance(spec, IppoSpec) else CentralValue
        value = value_class(encoder, spec.embed_dim, spec.critic_hidden)
    return PpoLearner(spec=spec, policy=policy.to(device), value=value.to(device), position_scale=observation.position_scale)
