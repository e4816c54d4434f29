"""Spec models of the on-policy learners: MAPPO, IPPO, TarMAC and COMA (docs/learners.md).

The paper gives no hyperparameters for its baselines, so each default is its
reference implementation's where it transfers, named in the field's
description: **OP** is marlbenchmark/on-policy (MAPPO's authors), **EPM**
EPyMARL, **PM** PyMARL (COMA), **MG** the TarMAC baseline of MAGIC and the
TarMAC paper. Where this task needs another value the field says *ours* and
why. The loop settings every on-policy learner needs (rollout length,
epochs, minibatches) are fields here, not of the shared ``training`` block,
which counts frames, environments and evaluations for every learner alike.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ldectl.specs.actions import DiscreteVelocitySpec
from ldectl.specs.base import SpecModel
from ldectl.specs.shaping import ShapingSpec


class _OnPolicySpec(SpecModel):
    """Fields every on-policy learner shares: the rollout, the discount, the optimiser, the networks."""

    rollout_steps: int = Field(
        default=40,
        ge=1,
        description=(
            "Batched world steps per rollout T; one rollout is T·num_envs frames and is followed by one update "
            "(ours: OP collects 25-step episodes on MPE; 40 steps of 64 environments is 2,560 frames, a tenth of an "
            "episode of every environment)."
        ),
    )
    stagger_starts: bool = Field(
        default=True,
        description=(
            "Spread the environments over the phases of an episode at the start: environment b begins by hovering "
            "b·max_steps/B steps, not counted as frames (ours: all B episodes would otherwise start and end together "
            "and every rollout would hold one phase of the episode only)."
        ),
    )
    gamma: float = Field(default=0.99, gt=0.0, le=1.0, description="Discount γ (OP, PM).")
    lr_actor: float = Field(default=5e-4, gt=0.0, description="Actor learning rate (OP `lr`, PM).")
    lr_critic: float = Field(default=5e-4, gt=0.0, description="Critic learning rate (OP `critic_lr`, PM).")
    adam_eps: float = Field(default=1e-5, gt=0.0, description="Adam ε (OP `opti_eps`).")
    max_grad_norm: float | None = Field(
        default=10.0, gt=0.0, description="Gradient norm clip of each optimiser; null disables it (OP, PM)."
    )
    encoder: Literal["gat", "mlp"] = Field(
        default="gat",
        description="The actor's observation encoder: the GAT of LDE-MADDPG, or the flat MLP of MADDPG (ours).",
    )
    critic_encoder: Literal["gat", "mlp"] = Field(
        default="mlp",
        description=(
            "The critic's own encoder (ours: the critic is needed only in training, and a GAT pass costs about 25 "
            "times the flat MLP's per drone; OP's critic is an MLP too)."
        ),
    )
    embed_dim: int = Field(default=64, ge=1, description="Embedding size d_z of the encoders (ours, as LDE-MADDPG).")
    gat_layers: int = Field(default=2, ge=1, le=8, description="Graph-attention layers of the GAT encoder (ours, as LDE-MADDPG).")
    gat_heads: int = Field(default=4, ge=1, le=16, description="Attention heads per GAT layer (ours, as LDE-MADDPG).")
    actor_hidden: list[int] = Field(
        default_factory=lambda: [64, 64], min_length=1, description="Actor MLP widths after the encoder (OP `hidden_size` 64, 2 layers)."
    )
    critic_hidden: list[int] = Field(
        default_factory=lambda: [64, 64], min_length=1, description="Critic MLP widths after the encoder (OP)."
    )
    own_velocity: bool = Field(
        default=False,
        description="Let the encoders read the drone's own velocity, under first-order dynamics its last command (ours, as LDE-MADDPG).",
    )
    slot_fine_gain: float = Field(
        default=10.0, gt=0.0, description="Gain of the encoders' fine copy of the slot offset (ours, as LDE-MADDPG)."
    )
    value_norm: bool = Field(
        default=True,
        description="Learn values in units of a running mean and std of the returns (OP `use_valuenorm`; EPM `standardise_returns`).",
    )
    value_norm_beta: float = Field(
        default=0.99999, gt=0.0, lt=1.0, description="Decay of the value normaliser's running moments per minibatch (OP)."
    )


class _PpoSpec(_OnPolicySpec):
    """The clipped-surrogate update shared by MAPPO, IPPO and TarMAC (OP r_mappo)."""

    gae_lambda: float = Field(default=0.95, ge=0.0, le=1.0, description="GAE λ (OP).")
    clip: float = Field(default=0.2, gt=0.0, description="PPO ratio clip ε, also the value clip in normalised units (OP `clip_param`).")
    entropy_coef: float = Field(
        default=0.001,
        ge=0.0,
        description=(
            "Weight of the entropy bonus (ours, BM's value for continuous actions on VMAS navigation; OP's 0.01 is for "
            "its discrete MPE heads, and on this task it grew the Gaussian's std while the mean learnt)."
        ),
    )
    value_loss_coef: float = Field(default=1.0, ge=0.0, description="Weight of the value loss (OP).")
    huber_delta: float = Field(default=10.0, gt=0.0, description="δ of the Huber value loss (OP).")
    clipped_value_loss: bool = Field(default=True, description="Clip the value update around the rollout's prediction (OP).")
    epochs: int = Field(
        default=5,
        ge=1,
        description=(
            "Passes over each rollout (ours: OP uses 15 on MPE and 5 on SMAC; each pass is most of an iteration's CPU "
            "time, so 15 would triple the cost of every frame on a budget counted in CPU minutes)."
        ),
    )
    minibatches: int = Field(
        default=4,
        ge=1,
        description=(
            "Minibatches per pass, split over environment steps so each holds whole swarms for the centralised value "
            "(ours: OP uses 1 on MPE, 2–4 on SMAC; 4 gives 20 gradient steps per rollout)."
        ),
    )
    advantage_norm: bool = Field(default=True, description="Standardise the advantages over the rollout (OP).")
    log_std_init: float = Field(
        default=-0.5,
        le=2.0,
        description=(
            "Initial log-std of the Gaussian before the squash, a learnt state-independent parameter per axis "
            "(ours: OP starts at 0, std 1, where the radial tanh puts most commands near full speed in random "
            "directions; std 0.2 learnt several times slower, as PPO moves the mean by about clip·std per update)."
        ),
    )
    learning_reward: Literal["own", "task"] = Field(
        default="own",
        description=(
            "Per-drone reward the drones learn from: `own` is each drone's own share of the global term plus its own "
            "terms (the world's credit reward), `task` the task's r_i (docs/task.md#reward), the shared team term plus the per-drone terms "
            "(ours: `own` gives each drone's advantage its own progress at full strength instead of 1/N of it)."
        ),
    )
    shaping: ShapingSpec = Field(
        default_factory=ShapingSpec,
        description=(
            "Potential-based progress shaping of the learning rewards, the MADDPG family's (ours; BM shapes VMAS "
            "navigation by position too; zero gains: off)."
        ),
    )


class MappoSpec(_PpoSpec):
    """MAPPO: a shared stochastic actor and a centralised value over every drone of the environment (OP)."""

    kind: Literal["mappo"] = "mappo"


class IppoSpec(_PpoSpec):
    """IPPO: MAPPO's update with each drone's value read from its own observation only."""

    kind: Literal["ippo"] = "ippo"


class TarmacSpec(_PpoSpec):
    """TarMAC: the MAPPO actor with rounds of targeted attention messages among one environment's drones."""

    kind: Literal["tarmac"] = "tarmac"
    comm_rounds: int = Field(default=2, ge=1, le=8, description="Message rounds R per decision (TarMAC paper, MG `comm_passes`).")
    comm_key_dim: int = Field(default=16, ge=1, description="Signature and query size (TarMAC paper, MG).")
    comm_value_dim: int = Field(default=32, ge=1, description="Message value size (TarMAC paper).")
    comm_radius: float | None = Field(
        default=None,
        gt=0.0,
        description="Only drones within this many metres exchange messages; null: every drone of the environment (ours).",
    )
    self_messages: bool = Field(
        default=True, description="A drone also attends to its own message (MG keeps self-communication)."
    )


class ComaSpec(_OnPolicySpec):
    """COMA: a counterfactual baseline over the discrete velocity set and a common team reward (PM, EPM)."""

    kind: Literal["coma"] = "coma"
    actions: DiscreteVelocitySpec = Field(
        default_factory=DiscreteVelocitySpec, description="The discrete velocity set the drones fly (shared with QMIX, VDN, ROMA)."
    )
    td_lambda: float = Field(default=0.8, ge=0.0, le=1.0, description="λ of the critic's TD(λ) targets (PM).")
    critic_hidden: list[int] = Field(
        default_factory=lambda: [128, 128], min_length=1, description="Critic MLP widths (PM COMA critic, 128-128)."
    )
    critic_lookahead: list[Literal["slot", "neighbours"]] = Field(
        default_factory=list,
        description=(
            "Features of where each command takes the drone one step ahead, read by the critic beside every action "
            "value: the MADDPG family's critic lookahead, `slot` and `neighbours` (ours, offered; [] is PM's critic, "
            "and on the tiny test task the lookahead made the policy settle early on a slow command)."
        ),
    )
    critic_epochs: int = Field(
        default=1, ge=1, description="Critic passes over each rollout (PM trains the critic once per batch)."
    )
    minibatches: int = Field(
        default=4,
        ge=1,
        description="Critic minibatches per pass over environment steps (ours: PM steps the critic once per time step of its batch).",
    )
    target_update_interval: int = Field(
        default=20,
        ge=1,
        description=(
            "Critic gradient steps between hard copies into the target critic (ours: PM copies every 200 critic "
            "steps of one time step of 8 episodes, about 1,600 environment steps; a step here sees a quarter "
            "rollout, 640 environment steps, so 200 would hold the target for 128,000 frames, nearly a whole run)."
        ),
    )
    entropy_coef: float = Field(default=0.01, ge=0.0, description="Weight of the entropy bonus on the actor (EPM).")
    advantage_norm: bool = Field(
        default=False,
        description=(
            "Standardise the counterfactual advantages over each actor minibatch, as MAPPO does (ours, offered; PM "
            "and EPM do not, and on s7 neither setting moved the 53-way policy from uniform within 130k frames)."
        ),
    )
    epsilon_start: float = Field(
        default=0.5, ge=0.0, le=1.0, description="Share of the uniform policy mixed into the actor's at the start (PM)."
    )
    epsilon_end: float = Field(default=0.01, ge=0.0, le=1.0, description="That share after annealing (PM).")
    epsilon_anneal_frames: int = Field(default=100_000, ge=1, description="Frames over which ε falls linearly (PM).")
    shaping: ShapingSpec = Field(
        default_factory=ShapingSpec,
        description=(
            "Potential-based progress shaping, summed over the drones into the common reward (ours, as MAPPO's; zero "
            "gains: off)."
        ),
    )


    @model_validator(mode="after")
    def _lookahead_once(self) -> ComaSpec:
        if len(set(self.critic_lookahead)) != len(self.critic_lookahead):
            raise ValueError(f"critic_lookahead {self.critic_lookahead} repeats an entry; give each part once")
        return self


ON_POLICY_SPECS: tuple[type[SpecModel], ...] = (MappoSpec, IppoSpec, TarmacSpec, ComaSpec)
"""The on-policy learners' spec models, in the order ``ALGORITHM_SPECS`` lists them."""
