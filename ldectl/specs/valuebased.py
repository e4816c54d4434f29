"""Specs of the value-decomposition learners: QMIX, VDN and ROMA over the discrete velocity set.

Defaults come from the reference implementations where they transfer
(oxwhirl/pymarl for QMIX and its mixer, hijkzzz/pymarl2 for Adam, the batch
and TD(λ), TonghanWang/ROMA for the role machinery) and are marked "ours"
where this task needs otherwise. The references count *episodes* for the
batch and the target update and single-environment *steps* for ε; here the
batch counts transitions, the target update counts gradient updates, and ε
anneals over frames (one frame = one step of one of the B environments, so
the same count of collected transitions whatever B is).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ldectl.specs.actions import DiscreteVelocitySpec
from ldectl.specs.base import FieldError, SpecModel
from ldectl.specs.shaping import ShapingSpec


def _value_shaping() -> ShapingSpec:
    """The shaping the value learners start from (ours; see ``shaping`` below)."""
    return ShapingSpec(far_gain=0.05, near_gain=1.0, near_radius=1.0)


class _ValueDecompositionSpec(SpecModel):
    """What QMIX, VDN and ROMA share: the action set, the utility network, the replay and the TD(λ) update."""

    actions: DiscreteVelocitySpec = Field(
        default_factory=DiscreteVelocitySpec, description="The discrete velocity set every drone picks from (ours)."
    )
    encoder: Literal["gat", "mlp"] = Field(
        default="gat",
        description="Observation encoder of the utility network: LDE-MADDPG's graph attention, or the flat padded MLP (ours).",
    )
    embed_dim: int = Field(default=64, ge=1, description="Embedding size d_z of the encoder (ours, as LDE-MADDPG).")
    gat_layers: int = Field(default=2, ge=1, le=8, description="Graph-attention layers of the GAT encoder (ours, as LDE-MADDPG).")
    gat_heads: int = Field(default=4, ge=1, le=16, description="Attention heads per layer (ours, as LDE-MADDPG).")
    own_velocity: bool = Field(
        default=False,
        description="Let the encoder read the drone's own velocity, which under first-order dynamics is its last command (ours).",
    )
    slot_fine_gain: float = Field(
        default=10.0, gt=0.0, description="Gain of the fine copy of the slot offset the encoder reads (ours, as LDE-MADDPG)."
    )
    utility_hidden: list[int] = Field(
        default_factory=lambda: [64], min_length=1,
        description="Hidden widths between the embedding and the utilities Q_i(o_i, ·) (pymarl's agent width 64).",
    )
    utility_lookahead: list[Literal["progress", "slot", "neighbours"]] = Field(
        default_factory=lambda: ["progress", "slot", "neighbours"],
        description=(
            "Per-action features the utilities read, where each discrete command takes the drone one step ahead: "
            "`progress`, the step's approach to the slot over the longest step; `slot`, the slot offset x − dt·v_a; "
            "`neighbours`, the sensed neighbours' offsets r + dt·(v_j − v_a) within 2·d_safe; added as a learnt "
            "linear term to every action's utility (ours, the counterpart of the MADDPG family's critic_lookahead; "
            "[] for pymarl's plain head)."
        ),
    )
    gamma: float = Field(default=0.99, gt=0.0, le=1.0, description="Discount γ (pymarl).")
    lr: float = Field(default=1e-3, gt=0.0, description="Adam learning rate of utilities and mixer (pymarl2).")
    batch_size: int = Field(
        default=64, ge=1,
        description=(
            "Transitions per update, batch_size / sequence_length sequences of one environment each (ours: pymarl2 "
            "takes 128 episodes; 64 transitions at training.updates_per_step per batched step is what a 2-core CPU "
            "trains in minutes, the MADDPG family's batch)."
        ),
    )
    sequence_length: int = Field(
        default=4, ge=1,
        description=(
            "Consecutive steps of one environment per sampled sequence, the horizon of the λ-returns; 1 gives "
            "one-step targets (ours: pymarl samples whole episodes, up to 400 steps here)."
        ),
    )
    td_lambda: float = Field(
        default=0.6, ge=0.0, le=1.0, description="λ of the TD(λ) targets within each sequence; 0 is one-step Q-learning (pymarl2)."
    )
    double_q: bool = Field(
        default=True, description="Pick the next action with the online utilities, value it with the target ones (pymarl)."
    )
    target_update_interval: int = Field(
        default=200, ge=1,
        description="Updates between hard copies of the online networks into the targets (pymarl's 200, counted in episodes there).",
    )
    max_grad_norm: float | None = Field(default=10.0, gt=0.0, description="Gradient norm clip; null disables it (pymarl).")
    buffer_size: int = Field(
        default=1_000_000, ge=1, description="Replay capacity in transitions (ours; pymarl keeps 5,000 episodes)."
    )
    epsilon_start: float = Field(default=1.0, ge=0.0, le=1.0, description="ε of ε-greedy at frame 0 (pymarl).")
    epsilon_finish: float = Field(default=0.05, ge=0.0, le=1.0, description="ε after the anneal (pymarl).")
    epsilon_anneal_frames: int = Field(
        default=100_000, ge=1,
        description=(
            "Frames over which ε falls linearly, counted over all B environments (pymarl2's 100,000 steps of one "
            "environment; ours: one frame is one transition, whatever B)."
        ),
    )
    shaping: ShapingSpec = Field(
        default_factory=_value_shaping,
        description=(
            "Potential-based progress shaping added per drone to the common reward the TD targets use (ours; "
            "zero gains disable it). far_gain 0.05 ≈ w_g/(N·L·(1 − γ)) for diamond-9 on s7: its slope term alone pays "
            "a drone hovering far away about what the global term costs it."
        ),
    )

    @model_validator(mode="after")
    def _whole_sequences(self) -> _ValueDecompositionSpec:
        if len(set(self.utility_lookahead)) != len(self.utility_lookahead):
            raise FieldError("utility_lookahead", f"utility_lookahead {self.utility_lookahead} repeats an entry; give each part once")
        if self.batch_size % self.sequence_length:
            raise FieldError(
                "batch_size",
                f"batch_size {self.batch_size} is not a multiple of sequence_length {self.sequence_length}; "
                "give a batch of whole sequences",
            )
        if self.epsilon_finish > self.epsilon_start:
            raise FieldError("epsilon_finish", f"epsilon_finish {self.epsilon_finish} exceeds epsilon_start {self.epsilon_start}")
        return self


class _MixingSpec(SpecModel):
    """QMIX's monotonic mixer (pymarl's sizes) and the global state it reads."""

    mixing_embed_dim: int = Field(default=32, ge=1, description="Width of the mixing layer (pymarl).")
    hypernet_embed: int = Field(default=64, ge=1, description="Hidden width of the two-layer hypernetworks (pymarl).")
    state_embed: int = Field(
        default=64, ge=1, description="Width of the drone and obstacle tokens the mixer pools the global state into (ours)."
    )


class QmixSpec(_MixingSpec, _ValueDecompositionSpec):
    """QMIX: shared per-drone utilities mixed by a monotonic network whose weights come from the global state."""

    kind: Literal["qmix"] = "qmix"


class VdnSpec(_ValueDecompositionSpec):
    """VDN: the same utilities, summed (Q_tot = Σ_i Q_i)."""

    kind: Literal["vdn"] = "vdn"


class RomaSpec(_MixingSpec, _ValueDecompositionSpec):
    """ROMA: QMIX with stochastic roles ρ_i ~ N(μ(o_i), σ²) that generate each drone's utility head."""

    kind: Literal["roma"] = "roma"
    latent_dim: int = Field(default=3, ge=1, description="Role dimension (ROMA).")
    var_floor: float = Field(default=0.002, gt=0.0, description="Lower bound of each role variance σ² (ROMA).")
    role_hidden: int = Field(
        default=16, ge=1, description="Hidden width of the role, posterior, role-to-weights and dissimilarity nets (ROMA's NN_HIDDEN_SIZE)."
    )
    h_loss_weight: float = Field(default=1e-2, ge=0.0, description="Weight of the role entropy in the identifiability loss (ROMA's code).")
    kl_loss_weight: float = Field(
        default=1e-4, gt=0.0, description="Weight of KL(role ‖ posterior) in the identifiability loss; its inverse clamps that loss (ROMA's code)."
    )
    dis_loss_weight: float = Field(default=1e-6, ge=0.0, description="Weight of the specialisation loss (ROMA's code).")
