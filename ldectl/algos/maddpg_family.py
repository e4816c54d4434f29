"""One update shared by LDE-MADDPG, GAT-MADDPG and MADDPG (paper §III, docs/learners.md).

``MaddpgFamily`` owns the networks, their targets and optimisers, and the
update; the trainer owns collection, exploration schedules and replay.

Networks. By default (``shared_encoder``, ours) one encoder produces the z_i
that both the actor and the critics read, as docs/learners.md#lde-maddpg writes μ(z_i) and
Q_g(z_1:N, a_1:N) over the same embeddings. The encoder learns from the
critic loss only; the actor reads detached embeddings, so the actor loss
moves the actor head alone. One encoder pass on o and one target pass on o′
serve the whole update: the GAT is most of an update's cost, so this is
about 2.4x faster than separate encoders. With ``shared_encoder: false`` the
policy and the critics each have their own encoder (the policy encoder
learning from the actor loss, the critic encoder from the critic loss).

Targets (eq. 3, 13, 18). With done = *terminated* (a time-limit truncation
bootstraps):
  y   = r_team + γ(1 − done)·Q_g′(z′, μ′(o′))
  y_i = r_i    + γ(1 − done)·Q_l′(z_i′, μ′(o_i′), z̄′)
where primes are target networks, z′ the target critic encoder on o′ and
μ′ the target policy.

Learning rewards (ours, both documented in the spec). The replay holds the
r_i the trainer chose: for LDE-MADDPG by default (``local_reward: own``) the
drone's own share of the global term instead of the swarm mean, so that a
drone's local critic sees its own progress at full strength rather than
diluted by 1/N (the team reward, and so the global critic, is unchanged).
Both critics then learn from r + F, F_i = γ(1 − done)·Φ_i(o′) − Φ_i(o) a
potential-based progress shaping (``shaping``): it leaves the task's optimal
policies unchanged and puts the "this step brings me closer" signal in the
immediate reward, where a young critic can see it.

Lookahead (ours, ``critic_lookahead``). Beside each a_i the critics read
features of where a_i takes drone i one step ahead, exact under first-order
dynamics: the slot offset x_i − dt·a_i and the sensed neighbours' offsets
r_ij + dt·(v_j − a_i) (:meth:`lookahead`). They are functions of (o, a), so
Q(z, a, lookahead(o, a)) is still a critic of the state and the action; the
actor's gradient flows through them, which is the point: "this command
lands on the slot" becomes a feature instead of a learnt subtraction.

Members (ours). One object trains G independent learners side by side
(``ldectl train --seeds``): every network is stacked (:mod:`ldectl.nn.stacked`),
each member with its own weights, optimiser moments, target-noise seed and
losses; a single run is G = 1. The single-run methods (:meth:`act`,
:meth:`update`, :meth:`state_dict`, …) take and give tensors without the member
dimension; :meth:`act_members` and :meth:`update_members` take it first. On
one thread, member g computes bit for bit what a single run of its seed does.

Critic loss (eq. 3): mean over the batch of (y − Q_g)² + λ·Σ_i (y_i − Q_l,i)²,
the sum over drones as the paper writes it.

Actor loss (eq. 22). The paper gives drone i the gradient
∇θ μ(o_i)·(∂Q_g/∂a_i + β ∂Q_l,i/∂a_i). With one actor shared by all drones,
θ's gradient is the sum of these over i, and by the chain rule that sum is
exactly the gradient of Q_g(z, μ(o_1), …, μ(o_N)) + β·Σ_i Q_l,i(z_i, μ(o_i), z̄)
(z̄ comes from the critic encoder, so only a_i depends on θ in Q_l,i). Hence
  actor loss = −mean_batch[Q_g + β·Σ_i Q_l,i].
Dividing the local sum by N would turn β into β/N; dividing the whole loss by
N only rescales a gradient that Adam normalises anyway, so neither is done.
Because the team reward is the mean of the r_i (docs/task.md#reward), ∂Q_g/∂a_i carries
about 1/N of drone i's own return while Q_l,i carries all of it: at β = 0.3
and N = 9 the local critic is the larger signal for a drone's own safety,
in keeping with the role the paper gives it; tune β in the spec.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from ldectl.algos.learner import Batch
from ldectl.algos.maddpg_networks import (
    NETWORKS,
    MaddpgFamilySpec,
    build_encoder,
    build_member_networks,
    build_policy,
    lookahead_of,
)
from ldectl.algos.members import MemberNetworks
from ldectl.algos.shaping import progress_potential
from ldectl.algos.stacked_adam import (
    clip_members,
    load_member_optimizer_state,
    member_optimizer_state,
    parameters_of,
    stacked_adam,
)
from ldectl.nn.actor import ActionSpace, Policy
from ldectl.nn.critics import Lookahead
from ldectl.sim.types import Observation
from ldectl.specs.experiment import LdeMaddpgSpec, ShapingSpec
from ldectl.specs.scenario import DroneSpec, ObservationSpec

if TYPE_CHECKING:
    from ldectl.sim.world import StepResult

__all__ = ["NETWORKS", "MaddpgFamily", "MaddpgFamilySpec", "build_encoder", "build_maddpg_family", "build_maddpg_group",
           "build_policy"]



class MaddpgFamily:
    """Online and target networks, Adam optimisers and the update of G stacked MADDPG-family learners.

    ``members`` holds each member's plain online networks by name (:data:`NETWORKS`;
    ``critic_encoder`` None for the shared encoder, ``local_critic`` None without one),
    all of one architecture; ``noise_seeds`` one target-noise seed per member.
    """

    def __init__(
        self,
        *,
        kind: str,
        members: Sequence[Mapping[str, nn.Module | None]],
        gamma: float,
        tau: float,
        lr_actor: float,
        lr_critic: float,
        beta: float,
        lam: float,
        max_grad_norm: float | None,
        position_scale: float,
        action_penalty: float = 0.0,
        shaping: ShapingSpec | None = None,
        target_noise: float = 0.0,
        target_noise_clip: float = 0.0,
        noise_seeds: Sequence[int] = (0,),
        lookahead: Lookahead | None = None,
        own_credit: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        if not members or len(noise_seeds) != len(members):
            raise ValueError(f"{len(members)} members and {len(noise_seeds)} noise seeds: give one seed per member")
        self.kind = kind
        self.members = len(members)
        self.own_credit = own_credit
        self.gamma, self.tau, self.beta, self.lam = gamma, tau, beta, lam
        self.max_grad_norm = max_grad_norm
        self.action_penalty = action_penalty
        self.shaping = shaping if shaping is not None else ShapingSpec(far_gain=0.0, near_gain=0.0)
        self.position_scale = position_scale
        self._lookahead = lookahead
        self.target_noise, self.target_noise_clip = target_noise, target_noise_clip
        self.noise_seeds = [int(s) for s in noise_seeds]
        present = [name for name in NETWORKS if members[0].get(name) is not None]
        self.shared_encoder = "critic_encoder" not in present
        self.nets = MemberNetworks([{name: m[name] for name in present} for m in members], targets=present, device=device)
        n = self.nets
        self._policy: Policy = n["policy"]  # type: ignore[assignment]
        self._target_policy: Policy = n["target_policy"]  # type: ignore[assignment]
        self._critic_encoder = self._policy.encoder if self.shared_encoder else n["critic_encoder"]
        self._target_critic_encoder = self._target_policy.encoder if self.shared_encoder else n["target_critic_encoder"]
        self._global_critic, self._target_global_critic = n["global_critic"], n["target_global_critic"]
        self._local_critic, self._target_local_critic = n.get("local_critic"), n.get("target_local_critic")
        critic_params = [*self._critic_encoder.parameters(), *self._global_critic.parameters()]
        if self._local_critic is not None:
            critic_params += list(self._local_critic.parameters())
        actor_params = self._policy.actor.parameters() if self.shared_encoder else self._policy.parameters()
        self.actor_optimizer = stacked_adam(list(actor_params), lr_actor)
        self.critic_optimizer = stacked_adam(critic_params, lr_critic)
        self.updates = 0

    @property
    def action_space(self) -> ActionSpace:
        return self._policy.action_space

    # ------------------------------------------------------------------ networks

    def modules(self) -> dict[str, nn.Module]:
        """Member 0's networks (all of a single run's) by name, targets included, as plain modules whose
        parameters are views of the stacked ones (:meth:`MemberNetworks.view`)."""
        return self.nets.views(0)

    def member_policy(self, g: int) -> Policy:
        """Member g's policy as a plain module: what its evaluations fly and its checkpoints store."""
        return self.nets.view(g, "policy")  # type: ignore[return-value]

    @property
    def policy(self) -> Policy:
        return self.member_policy(0)

    @property
    def target_policy(self) -> Policy:
        return self.nets.view(0, "target_policy")  # type: ignore[return-value]

    @property
    def critic_encoder(self) -> nn.Module:
        return self.policy.encoder if self.shared_encoder else self.nets.view(0, "critic_encoder")

    @property
    def target_critic_encoder(self) -> nn.Module:
        return self.target_policy.encoder if self.shared_encoder else self.nets.view(0, "target_critic_encoder")

    @property
    def global_critic(self) -> nn.Module:
        return self.nets.view(0, "global_critic")

    @property
    def target_global_critic(self) -> nn.Module:
        return self.nets.view(0, "target_global_critic")

    @property
    def local_critic(self) -> nn.Module | None:
        return self.nets.view(0, "local_critic") if self._local_critic is not None else None

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """``actor``: policy encoder + actor (lr_actor); ``critic``: critic encoder + critics (lr_critic)."""
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}

    # ------------------------------------------------------------------ acting

    @torch.no_grad()
    def act(self, obs: Observation, noise_std: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (B, N, A) in m/s of a single run: the policy plus Gaussian noise of std ``noise_std``·v_max,
        clipped to the action space. The noise is drawn on the generator's device and moved to the actions'."""
        return self.action_space.with_noise(self.act_members(obs.map(lambda t: t.unsqueeze(0)))[0], noise_std, generator)

    @torch.no_grad()
    def act_members(self, obs: Observation) -> torch.Tensor:
        """Every member's policy actions (G, B, N, A) for observations (G, B, N, …), without exploration."""
        return self._policy(obs)

    # ------------------------------------------------------------------ learning

    def potential(self, obs: Observation) -> torch.Tensor:
        """Φ_i (…, N) of the progress shaping: −k·d − k_near·ρ·log(1 + d/ρ), d = ‖p_i − slot_i‖ in metres.

        Its slope is k + k_near/(1 + d/ρ): about k far from the slot, k + k_near at it.
        """
        return progress_potential(obs, self.shaping, self.position_scale)

    @torch.no_grad()
    def learning_rewards(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-drone (…, S, N) and team (…, S) rewards the TD targets use: the stored ones plus the progress shaping
        F_i = γ(1 − done)·Φ_i(o′) − Φ_i(o) (:meth:`potential`); the team reward gains the mean of the F_i."""
        if self.shaping.far_gain == 0.0 and self.shaping.near_gain == 0.0:
            return batch.rewards, batch.team_reward
        not_done = 1.0 - batch.terminated.to(batch.rewards.dtype)
        shaping = self.gamma * not_done.unsqueeze(-1) * self.potential(batch.next_obs) - self.potential(batch.obs)
        if batch.agent_mask is not None:  # padded drones earn no shaping and count in no mean
            shaping = shaping * batch.agent_mask.to(shaping.dtype)
            return batch.rewards + shaping, batch.team_reward + shaping.sum(-1) / batch.agent_mask.sum(-1).clamp_min(1)
        return batch.rewards + shaping, batch.team_reward + shaping.mean(-1)

    def lookahead(self, obs: Observation, actions: torch.Tensor) -> torch.Tensor | None:
        """The action-dependent critic features of the spec's ``critic_lookahead`` (:class:`Lookahead`);
        None without any."""
        return self._lookahead(obs, actions) if self._lookahead is not None else None

    def _target_noise(self, like: torch.Tensor) -> torch.Tensor:
        """Clipped Gaussian noise for the target actions (G, S, N, A) (or a single run's (S, N, A)), each
        member's drawn from (its noise seed, update number), so that a resumed run draws what the
        uninterrupted one would and a member draws what its seed alone would."""
        single = like.dim() == 3
        shape = like.shape if single else like.shape[1:]
        draws = []
        for seed in self.noise_seeds[:1] if single else self.noise_seeds:
            generator = torch.Generator().manual_seed((seed * 1_000_003 + self.updates) % 2**63)
            draws.append(torch.randn(shape, generator=generator))
        noise = (draws[0] if single else torch.stack(draws)).to(like.device, like.dtype)
        limit = self.target_noise_clip * self.action_space.v_max
        return (noise * (self.target_noise * self.action_space.v_max)).clamp_(-limit, limit)

    @torch.no_grad()
    def targets(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A single run's TD targets y (S,) and y_i (S, N) (see :meth:`member_targets`)."""
        y_global, y_local = self.member_targets(batch.with_members())
        return y_global[0], (y_local[0] if y_local is not None else None)

    @torch.no_grad()
    def member_targets(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
        """TD targets y (G, S) and y_i (G, S, N), the latter None without a local critic.

        y = r_team + γ(1−done)·Q_g′(z′, μ′(o′)) and y_i = r_i + γ(1−done)·Q_l′(z_i′, μ′(o_i′), z̄′),
        done = terminated only: a time-limit truncation bootstraps.
        """
        not_done = 1.0 - batch.terminated.to(batch.team_reward.dtype)
        if self.shared_encoder:
            next_z = self._target_policy.encoder(batch.next_obs)
            next_actions = self._target_policy.actor(next_z)
        else:
            next_actions = self._target_policy(batch.next_obs)
            next_z = self._target_critic_encoder(batch.next_obs)
        if self.target_noise > 0.0:
            next_actions = self.action_space.clip(next_actions + self._target_noise(next_actions))
        next_extra = self.lookahead(batch.next_obs, next_actions)
        masked = _mask_kwargs(batch)
        next_q = self._target_global_critic(next_z, next_actions, next_extra, **masked)
        rewards, team_reward = self.learning_rewards(batch)
        y_global = team_reward + self.gamma * not_done * next_q
        if self._target_local_critic is None:
            return y_global, None
        next_local = self._target_local_critic(next_z, next_actions, next_extra, **masked)
        return y_global, rewards + self.gamma * not_done.unsqueeze(-1) * next_local

    def update(self, batch: Batch) -> dict[str, float]:
        """One update of a single run (G = 1) from ``batch`` (S transitions); returns scalar stats."""
        return self.update_members(batch.with_members())[0]

    def update_members(self, batch: Batch) -> list[dict[str, float]]:
        """One gradient step on every member's critics, one on its actor, then a soft target update.

        ``batch`` has the member dimension first (G, S, …); returns each member's scalar stats.
        Losses are per member (G,); their sum is differentiated, which gives each member the
        gradient of its own loss.
        """
        obs, actions = batch.obs, batch.actions
        y_global, y_local = self.member_targets(batch)
        # a padded world's transitions: every sum and mean over drones counts the real ones alone
        masked = _mask_kwargs(batch)
        real = batch.agent_mask.to(actions.dtype) if batch.agent_mask is not None else None

        # update critics
        z = self._critic_encoder(obs)
        extra = self.lookahead(obs, actions)
        q_global = self._global_critic(z, actions, extra, **masked)  # (G, S)
        global_loss = (y_global - q_global).square().mean(-1)
        critic_loss = global_loss
        stats = {"global_critic_loss": global_loss, "q_global": q_global.mean(-1)}
        if self._local_critic is not None and y_local is not None:
            q_local = self._local_critic(z, actions, extra, **masked)  # (G, S, N)
            local_error = (y_local - q_local).square()
            local_loss = (local_error if real is None else local_error * real).sum(-1).mean(-1)
            critic_loss = critic_loss + self.lam * local_loss
            stats |= {"local_critic_loss": local_loss, "q_local": q_local.mean((-2, -1))}
        stats["critic_loss"] = critic_loss
        stats["critic_grad_norm"] = self._step(self.critic_optimizer, critic_loss)

        # update actor (against the critics just updated; their weights stay fixed here)
        if self.shared_encoder:
            z = z.detach()  # the embeddings the critic step saw; the actor loss does not move the encoder
            raw = self._policy.actor.net(z)
        else:
            with torch.no_grad():
                z = self._critic_encoder(obs)
            raw = self._policy.actor.net(self._policy.encoder(obs))
        policy_actions = self.action_space.squash(raw)
        extra = self.lookahead(obs, policy_actions)
        objective = self._global_critic(z, policy_actions, extra, **masked)  # (G, S)
        if self._local_critic is not None and self.beta > 0.0:
            local_q = self._local_critic(z, policy_actions, extra, **masked)
            objective = objective + self.beta * (local_q if real is None else local_q * real).sum(-1)
        # A small penalty on the pre-squash output keeps the actor out of tanh
        # saturation, where its direction and speed stop receiving gradient (ours).
        if real is None:
            penalty = raw.square().sum(-1).mean((-2, -1))
        else:
            penalty = ((raw.square().sum(-1) * real).sum(-1) / real.sum(-1).clamp_min(1.0)).mean(-1)
        actor_loss = -objective.mean(-1) + self.action_penalty * penalty
        stats["actor_loss"] = actor_loss
        stats["actor_grad_norm"] = self._step(self.actor_optimizer, actor_loss)

        # soft-update targets
        self.soft_update_targets()
        self.updates += 1
        values = torch.stack([v.detach().float() for v in stats.values()]).T.tolist()  # one device sync
        return [dict(zip(stats, row, strict=True)) for row in values]

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> torch.Tensor:
        """Gradients of each member's ``loss`` (G,) for this optimiser's parameters only, clipped per member,
        then one step; returns the unclipped norms (G,)."""
        params = parameters_of(optimizer)
        grads = torch.autograd.grad(loss.sum(), params, allow_unused=True)
        norm = clip_members(grads, self.members, self.max_grad_norm)
        for p, g in zip(params, grads, strict=True):
            # the fused step reads a strided gradient another way than a contiguous one, member results included
            p.grad = g.contiguous() if g is not None else None
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return norm

    @torch.no_grad()
    def soft_update_targets(self) -> None:
        """ω′ ← τ·ω + (1 − τ)·ω′ for every target network (eq. 5), one fused call over all parameters."""
        targets, online = [], []
        for name, module in self.nets.items():
            if not name.startswith("target_"):
                targets += list(self.nets[f"target_{name}"].parameters())
                online += list(module.parameters())
        torch._foreach_lerp_(targets, online, self.tau)

    # ------------------------------------------------------------------ state

    def rewards_for(self, step: StepResult) -> torch.Tensor:
        """The r_i (B, N) the replay keeps: each drone's own share of the global term with
        ``local_reward: own`` (its credit reward), else the task's reward with the shared 1/N mean."""
        return step.credit_reward if self.own_credit else step.reward

    def state_dict(self) -> dict[str, Any]:
        """A single run's state (member 0, see :meth:`member_state_dict`)."""
        return self.member_state_dict(0)

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a single run's state (into member 0, see :meth:`load_member_state_dict`)."""
        self.load_member_state_dict(0, state)

    def member_state_dict(self, g: int) -> dict[str, Any]:
        """Everything an exact resume of member g needs, as one nested mapping (copies), in the format
        of a single run's learner.

        ``modules``: every network's state dict, targets included;
        ``optimizers``: each Adam's state dict (moments and step counts);
        ``updates`` and ``noise_seed`` (the seed of the target-smoothing noise).
        """
        return {
            "modules": self.nets.member_state(g),
            "optimizers": {name: member_optimizer_state(optimizer, g) for name, optimizer in self.optimizers().items()},
            "updates": self.updates,
            "noise_seed": self.noise_seeds[g],
        }

    def load_member_state_dict(self, g: int, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`member_state_dict` (or a single run's :meth:`state_dict`) returned into member g;
        every member must be at the same update count. ValueError if it does not fit."""
        names, optimizers = self.nets.names(), self.optimizers()
        if set(state.get("modules", {})) != set(names) or set(state.get("optimizers", {})) != set(optimizers):
            raise ValueError(
                f"state holds networks {sorted(state.get('modules', {}))} and optimisers {sorted(state.get('optimizers', {}))}; "
                f"a {self.kind} learner has {sorted(names)} and {sorted(optimizers)}"
            )
        updates = int(state.get("updates", 0))
        if g > 0 and updates != self.updates:
            raise ValueError(f"member {g} has made {updates} updates and member 0 {self.updates}; members update together")
        self.nets.load_member_state(g, state["modules"], f"{self.kind} learner")
        for name, optimizer in optimizers.items():
            load_member_optimizer_state(optimizer, g, state["optimizers"][name])
        self.updates = updates
        self.noise_seeds[g] = int(state.get("noise_seed", self.noise_seeds[g]))


# ---------------------------------------------------------------------- building


def _mask_kwargs(batch: Batch) -> dict[str, torch.Tensor]:
    """The critics' ``mask`` argument for a padded world's batch; none otherwise (the plain code path)."""
    return {} if batch.agent_mask is None else {"mask": batch.agent_mask}


def build_maddpg_family(
    spec: MaddpgFamilySpec,
    drone: DroneSpec,
    observation: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float,
) -> MaddpgFamily:
    """The learner for ``spec.kind`` (one member); ``num_agents`` matters only for the concat critic, ``dt``
    (the scenario's time step) only for the critics' lookahead features. See :func:`build_member_networks`."""
    return build_maddpg_group(spec, drone, observation, num_agents, device, seeds=[seed], dt=dt)


def build_maddpg_group(
    spec: MaddpgFamilySpec,
    drone: DroneSpec,
    observation: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seeds: Sequence[int | None],
    dt: float,
) -> MaddpgFamily:
    """G learners of one spec stacked, member g's weights drawn from ``seeds[g]`` as a single run of it would."""
    if num_agents < 1:
        raise ValueError(f"num_agents {num_agents} must be at least 1")
    members = [build_member_networks(spec, drone, observation, num_agents, seed=seed, dt=dt) for seed in seeds]
    lookahead = lookahead_of(spec, drone, observation, dt)
    learner = MaddpgFamily(
        kind=spec.kind,
        members=members,
        gamma=spec.gamma,
        tau=spec.tau,
        lr_actor=spec.lr_actor,
        lr_critic=spec.lr_critic,
        beta=spec.beta if isinstance(spec, LdeMaddpgSpec) else 0.0,
        lam=spec.lam if isinstance(spec, LdeMaddpgSpec) else 0.0,
        max_grad_norm=spec.max_grad_norm,
        action_penalty=spec.action_penalty,
        shaping=spec.shaping,
        target_noise=spec.target_noise,
        target_noise_clip=spec.target_noise_clip,
        noise_seeds=[seed if seed is not None else 0 for seed in seeds],
        position_scale=observation.position_scale,
        lookahead=lookahead if lookahead.parts else None,
        own_credit=isinstance(spec, LdeMaddpgSpec) and spec.local_reward == "own",
        device=device,
    )
    return learner
