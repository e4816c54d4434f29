"""One update shared by LDE-MADDPG, GAT-MADDPG and MADDPG (paper §III, SPEC §11–12).

``MaddpgFamily`` owns the networks, their targets and optimisers, and the
update; the trainer owns collection, exploration schedules and replay.

Networks. By default (``shared_encoder``, ours) one encoder produces the z_i
that both the actor and the critics read, as SPEC §11 writes μ(z_i) and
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
Because the team reward is the mean of the r_i (SPEC §7), ∂Q_g/∂a_i carries
about 1/N of drone i's own return while Q_l,i carries all of it: at β = 0.3
and N = 9 the local critic is the larger signal for a drone's own safety,
in keeping with the role the paper gives it; tune β in the spec.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from ldectl.algos.learner import Batch
from ldectl.algos.shaping import progress_potential
from ldectl.nn.actor import ActionSpace, Actor, Policy
from ldectl.nn.critics import NEIGHBOUR_REACH, ConcatCritic, LocalCritic, Lookahead, SetCritic
from ldectl.nn.encoders import GATEncoder, MLPEncoder
from ldectl.sim.types import Observation
from ldectl.specs.experiment import LdeMaddpgSpec, MaddpgSpec, ShapingSpec
from ldectl.specs.scenario import DroneSpec, ObservationSpec

if TYPE_CHECKING:
    from ldectl.sim.world import StepResult

MaddpgFamilySpec = LdeMaddpgSpec | MaddpgSpec  # GatMaddpgSpec is an LdeMaddpgSpec


def _target_copy(module: nn.Module) -> nn.Module:
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class MaddpgFamily:
    """Online and target networks, Adam optimisers and the update of one MADDPG-family learner."""

    def __init__(
        self,
        *,
        kind: str,
        policy: Policy,
        critic_encoder: nn.Module | None,
        global_critic: nn.Module,
        local_critic: LocalCritic | None,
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
        noise_seed: int = 0,
        lookahead: Lookahead | None = None,
        own_credit: bool = False,
    ) -> None:
        self.kind = kind
        self.own_credit = own_credit
        self.gamma, self.tau, self.beta, self.lam = gamma, tau, beta, lam
        self.max_grad_norm = max_grad_norm
        self.action_penalty = action_penalty
        self.shaping = shaping if shaping is not None else ShapingSpec(far_gain=0.0, near_gain=0.0)
        self.position_scale = position_scale
        self._lookahead = lookahead
        self.target_noise, self.target_noise_clip, self.noise_seed = target_noise, target_noise_clip, noise_seed
        self.policy = policy
        self.shared_encoder = critic_encoder is None
        self.critic_encoder = policy.encoder if critic_encoder is None else critic_encoder
        self.global_critic = global_critic
        self.local_critic = local_critic
        self.target_policy = _target_copy(policy)
        self.target_critic_encoder = self.target_policy.encoder if self.shared_encoder else _target_copy(self.critic_encoder)
        self.target_global_critic = _target_copy(global_critic)
        self.target_local_critic = _target_copy(local_critic) if local_critic is not None else None
        critic_params = [*self.critic_encoder.parameters(), *global_critic.parameters()]
        if local_critic is not None:
            critic_params += list(local_critic.parameters())
        actor_params = policy.actor.parameters() if self.shared_encoder else policy.parameters()
        self.actor_optimizer = torch.optim.Adam(actor_params, lr=lr_actor)
        self.critic_optimizer = torch.optim.Adam(critic_params, lr=lr_critic)
        self.updates = 0

    @property
    def action_space(self) -> ActionSpace:
        return self.policy.action_space

    def modules(self) -> dict[str, nn.Module]:
        """Every network by name, targets included (the local critic only where there is one)."""
        named: dict[str, nn.Module | None] = {
            "policy": self.policy,
            "critic_encoder": None if self.shared_encoder else self.critic_encoder,
            "global_critic": self.global_critic,
            "local_critic": self.local_critic,
            "target_policy": self.target_policy,
            "target_critic_encoder": None if self.shared_encoder else self.target_critic_encoder,
            "target_global_critic": self.target_global_critic,
            "target_local_critic": self.target_local_critic,
        }
        return {name: m for name, m in named.items() if m is not None}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """``actor``: policy encoder + actor (lr_actor); ``critic``: critic encoder + critics (lr_critic)."""
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}

    # ------------------------------------------------------------------ acting

    @torch.no_grad()
    def act(self, obs: Observation, noise_std: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (B, N, A) in m/s: the policy plus Gaussian noise of std ``noise_std``·v_max, clipped to the action space.

        The noise is drawn on the generator's device and moved to the actions'.
        """
        actions = self.policy(obs)
        if noise_std > 0.0:
            if generator is None:
                raise ValueError("act: noise_std > 0 needs a torch.Generator")
            noise = torch.randn(actions.shape, generator=generator, device=generator.device)
            actions = actions + (noise_std * self.action_space.v_max) * noise.to(actions.device, actions.dtype)
        return self.action_space.clip(actions)

    # ------------------------------------------------------------------ learning

    def potential(self, obs: Observation) -> torch.Tensor:
        """Φ_i (…, N) of the progress shaping (:func:`~ldectl.algos.shaping.progress_potential`)."""
        return progress_potential(obs, self.shaping, self.position_scale)

    @torch.no_grad()
    def learning_rewards(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-drone (S, N) and team (S,) rewards the TD targets use: the stored ones plus the progress shaping
        F_i = γ(1 − done)·Φ_i(o′) − Φ_i(o) (:meth:`potential`); the team reward gains the mean of the F_i."""
        if self.shaping.far_gain == 0.0 and self.shaping.near_gain == 0.0:
            return batch.rewards, batch.team_reward
        not_done = 1.0 - batch.terminated.to(batch.rewards.dtype)
        shaping = self.gamma * not_done.unsqueeze(-1) * self.potential(batch.next_obs) - self.potential(batch.obs)
        return batch.rewards + shaping, batch.team_reward + shaping.mean(-1)

    def lookahead(self, obs: Observation, actions: torch.Tensor) -> torch.Tensor | None:
        """The action-dependent critic features of the spec's ``critic_lookahead`` (:class:`Lookahead`);
        None without any."""
        return self._lookahead(obs, actions) if self._lookahead is not None else None

    def _target_noise(self, like: torch.Tensor) -> torch.Tensor:
        """Clipped Gaussian noise for the target actions, drawn from (noise seed, update number) so that a
        resumed run draws what the uninterrupted one would."""
        generator = torch.Generator().manual_seed((self.noise_seed * 1_000_003 + self.updates) % 2**63)
        noise = torch.randn(like.shape, generator=generator).to(like.device, like.dtype)
        limit = self.target_noise_clip * self.action_space.v_max
        return (noise * (self.target_noise * self.action_space.v_max)).clamp_(-limit, limit)

    @torch.no_grad()
    def targets(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
        """TD targets y (S,) and y_i (S, N), the latter None without a local critic.

        y = r_team + γ(1−done)·Q_g′(z′, μ′(o′)) and y_i = r_i + γ(1−done)·Q_l′(z_i′, μ′(o_i′), z̄′),
        done = terminated only: a time-limit truncation bootstraps.
        """
        not_done = 1.0 - batch.terminated.to(batch.team_reward.dtype)
        if self.shared_encoder:
            next_z = self.target_policy.encoder(batch.next_obs)
            next_actions = self.target_policy.actor(next_z)
        else:
            next_actions = self.target_policy(batch.next_obs)
            next_z = self.target_critic_encoder(batch.next_obs)
        if self.target_noise > 0.0:
            next_actions = self.action_space.clip(next_actions + self._target_noise(next_actions))
        next_extra = self.lookahead(batch.next_obs, next_actions)
        next_q = self.target_global_critic(next_z, next_actions, next_extra)
        rewards, team_reward = self.learning_rewards(batch)
        y_global = team_reward + self.gamma * not_done * next_q
        if self.target_local_critic is None:
            return y_global, None
        y_local = rewards + self.gamma * not_done.unsqueeze(-1) * self.target_local_critic(next_z, next_actions, next_extra)
        return y_global, y_local

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on the critics, one on the actor, then a soft target update; returns scalar stats."""
        obs, actions = batch.obs, batch.actions
        y_global, y_local = self.targets(batch)

        # update critics
        z = self.critic_encoder(obs)
        extra = self.lookahead(obs, actions)
        q_global = self.global_critic(z, actions, extra)
        global_loss = (y_global - q_global).square().mean()
        critic_loss = global_loss
        stats = {"global_critic_loss": global_loss, "q_global": q_global.mean()}
        if self.local_critic is not None and y_local is not None:
            q_local = self.local_critic(z, actions, extra)
            local_loss = (y_local - q_local).square().sum(-1).mean()
            critic_loss = critic_loss + self.lam * local_loss
            stats |= {"local_critic_loss": local_loss, "q_local": q_local.mean()}
        stats["critic_loss"] = critic_loss
        stats["critic_grad_norm"] = self._step(self.critic_optimizer, critic_loss)

        # update actor (against the critics just updated; their weights stay fixed here)
        if self.shared_encoder:
            z = z.detach()  # the embeddings the critic step saw; the actor loss does not move the encoder
            raw = self.policy.actor.net(z)
        else:
            with torch.no_grad():
                z = self.critic_encoder(obs)
            raw = self.policy.actor.net(self.policy.encoder(obs))
        policy_actions = self.action_space.squash(raw)
        extra = self.lookahead(obs, policy_actions)
        objective = self.global_critic(z, policy_actions, extra)
        if self.local_critic is not None and self.beta > 0.0:
            objective = objective + self.beta * self.local_critic(z, policy_actions, extra).sum(-1)
        # A small penalty on the pre-squash output keeps the actor out of tanh
        # saturation, where its direction and speed stop receiving gradient (ours).
        actor_loss = -objective.mean() + self.action_penalty * raw.square().sum(-1).mean()
        stats["actor_loss"] = actor_loss
        stats["actor_grad_norm"] = self._step(self.actor_optimizer, actor_loss)

        # soft-update targets
        self.soft_update_targets()
        self.updates += 1
        values = torch.stack([v.detach().float() for v in stats.values()]).tolist()  # one device sync
        return dict(zip(stats, values, strict=True))

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> torch.Tensor:
        """Gradients of ``loss`` for this optimiser's parameters only, clipped, then one step; returns the unclipped norm."""
        params = [p for group in optimizer.param_groups for p in group["params"]]
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        for p, g in zip(params, grads, strict=True):
            p.grad = g
        limit = self.max_grad_norm if self.max_grad_norm is not None else float("inf")
        norm = torch.nn.utils.clip_grad_norm_([p for p in params if p.grad is not None], limit)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return norm

    @torch.no_grad()
    def soft_update_targets(self) -> None:
        """ω′ ← τ·ω + (1 − τ)·ω′ for every target network (eq. 5)."""
        online = self.modules()
        for name, module in online.items():
            if name.startswith("target_"):
                continue
            for target_p, p in zip(online[f"target_{name}"].parameters(), module.parameters(), strict=True):
                target_p.lerp_(p, self.tau)

    # ------------------------------------------------------------------ state

    def rewards_for(self, step: StepResult) -> torch.Tensor:
        """The r_i (B, N) the replay keeps: each drone's own share of the global term with
        ``local_reward: own`` (its credit reward), else the task's reward with the shared 1/N mean."""
        return step.credit_reward if self.own_credit else step.reward

    def state_dict(self) -> dict[str, Any]:
        """Everything an exact resume needs, as one nested mapping (copies).

        ``modules``: every network's state dict, targets included;
        ``optimizers``: each Adam's state dict (moments and step counts);
        ``updates`` and ``noise_seed`` (the seed of the target-smoothing noise).
        """
        return {
            "modules": {name: _copied(module.state_dict()) for name, module in self.modules().items()},
            "optimizers": {name: copy.deepcopy(optimizer.state_dict()) for name, optimizer in self.optimizers().items()},
            "updates": self.updates,
            "noise_seed": self.noise_seed,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (from this kind of learner, with the same spec)."""
        modules, optimizers = self.modules(), self.optimizers()
        if set(state.get("modules", {})) != set(modules) or set(state.get("optimizers", {})) != set(optimizers):
            raise ValueError(
                f"state holds networks {sorted(state.get('modules', {}))} and optimisers {sorted(state.get('optimizers', {}))}; "
                f"a {self.kind} learner has {sorted(modules)} and {sorted(optimizers)}"
            )
        for name, module in modules.items():
            try:
                module.load_state_dict(state["modules"][name], strict=True)
            except RuntimeError as exc:
                raise ValueError(f"state of {name} does not fit this {self.kind} learner: {exc}") from exc
        for name, optimizer in optimizers.items():
            optimizer.load_state_dict(state["optimizers"][name])
        self.updates = int(state.get("updates", 0))
        self.noise_seed = int(state.get("noise_seed", self.noise_seed))


def _copied(tensors: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {key: value.detach().clone() for key, value in tensors.items()}


# ---------------------------------------------------------------------- building


def build_encoder(spec: MaddpgFamilySpec, observation: ObservationSpec) -> nn.Module:
    """The encoder the spec's algorithm uses: GAT for LDE-/GAT-MADDPG, the flat MLP for MADDPG."""
    if isinstance(spec, LdeMaddpgSpec):
        return GATEncoder(
            spec.embed_dim, layers=spec.gat_layers, heads=spec.gat_heads, own_velocity=spec.own_velocity,
            fine_gain=spec.slot_fine_gain,
        )
    return MLPEncoder(
        spec.embed_dim, observation.max_neighbours, observation.max_obstacles, own_velocity=spec.own_velocity,
        fine_gain=spec.slot_fine_gain,
    )


def build_policy(
    spec: MaddpgFamilySpec, drone: DroneSpec, observation: ObservationSpec, device: torch.device | str = "cpu"
) -> Policy:
    """A fresh policy of the spec's shape; load :meth:`MaddpgFamily.policy_state` into it to evaluate."""
    actor = Actor(spec.embed_dim, spec.actor_hidden, ActionSpace.from_drone(drone))
    return Policy(build_encoder(spec, observation), actor).to(device)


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
    """The learner for ``spec.kind``; ``num_agents`` matters only for the concat critic, ``dt`` (the
    scenario's time step) only for the critics' lookahead features.

    With ``seed`` the initial weights come from ``torch.manual_seed(seed)``
    without touching the global RNG; without it, from the global RNG. Weights
    are drawn on the CPU, so a seed gives the same network on every device.
    """
    if num_agents < 1:
        raise ValueError(f"num_agents {num_agents} must be at least 1")
    with torch.random.fork_rng(devices=[], enabled=seed is not None):
        if seed is not None:
            torch.manual_seed(seed)
        policy = build_policy(spec, drone, observation)
        critic_encoder = None if spec.shared_encoder else build_encoder(spec, observation)
        dims, scale, hidden = drone.action_dims, drone.v_max, spec.critic_hidden
        lookahead = Lookahead(
            parts=tuple(spec.critic_lookahead), dt=dt, position_scale=observation.position_scale,
            velocity_scale=observation.velocity_scale, fine_gain=spec.slot_fine_gain,
            reach=NEIGHBOUR_REACH * drone.safe_distance,
        )
        extra = lookahead.dims
        if isinstance(spec, MaddpgSpec) or spec.global_critic == "concat":
            global_critic: nn.Module = ConcatCritic(spec.embed_dim, dims, hidden, scale, num_agents, extra)
        else:
            global_critic = SetCritic(spec.embed_dim, dims, hidden, scale, extra)
        with_local = spec.kind == "lde-maddpg"
        local_critic = LocalCritic(spec.embed_dim, dims, hidden, scale, extra) if with_local else None
    beta = spec.beta if isinstance(spec, LdeMaddpgSpec) else 0.0
    lam = spec.lam if isinstance(spec, LdeMaddpgSpec) else 0.0
    learner = MaddpgFamily(
        kind=spec.kind,
        policy=policy.to(device),
        critic_encoder=critic_encoder.to(device) if critic_encoder is not None else None,
        global_critic=global_critic.to(device),
        local_critic=local_critic.to(device) if local_critic is not None else None,
        gamma=spec.gamma,
        tau=spec.tau,
        lr_actor=spec.lr_actor,
        lr_critic=spec.lr_critic,
        beta=beta,
        lam=lam,
        max_grad_norm=spec.max_grad_norm,
        action_penalty=spec.action_penalty,
        shaping=spec.shaping,
        target_noise=spec.target_noise,
        target_noise_clip=spec.target_noise_clip,
        noise_seed=seed if seed is not None else 0,
        position_scale=observation.position_scale,
        lookahead=lookahead if lookahead.parts else None,
        own_credit=isinstance(spec, LdeMaddpgSpec) and spec.local_reward == "own",
    )
    return learner
