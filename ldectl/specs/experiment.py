"""Experiment specs: what to train (algorithm and its hyperparameters), where, for how long.

The scenario and formation are given by shipped name, by path, or inline. The
algorithm is a discriminated union on ``kind``; each variant carries its own
hyperparameters with the paper's table-2 values as defaults.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from ldectl.names import LABEL_RULE, label_problem
from ldectl.specs.base import FieldError, SpecModel, VersionedSpec
from ldectl.specs.formation import FormationSpec
from ldectl.specs.limits import MAX_BATCH, MAX_LAYER_WIDTH, MAX_LAYERS, MAX_MINIBATCH, SEED_MAX, SEEDS_PER_EXPERIMENT
from ldectl.specs.mixing import FormationMixSpec, ScenarioMixSpec
from ldectl.specs.onpolicy import ComaSpec, IppoSpec, MappoSpec, TarmacSpec
from ldectl.specs.scenario import DroneSpec, ScenarioSpec
from ldectl.specs.shaping import ShapingSpec
from ldectl.specs.valuebased import QmixSpec, RomaSpec, VdnSpec

LayerWidth = Annotated[int, Field(ge=1, le=MAX_LAYER_WIDTH)]


class _OffPolicySpec(SpecModel):
    """Hyperparameters shared by the MADDPG family (paper table 2)."""

    gamma: float = Field(default=0.95, gt=0.0, le=1.0, description="Discount γ (paper).")
    tau: float = Field(default=0.01, gt=0.0, le=1.0, description="Soft target update rate τ (paper).")
    lr_actor: float = Field(
        default=1e-3, gt=0.0, description="Actor learning rate (ours; paper 1e-4, see --preset paper)."
    )
    lr_critic: float = Field(default=1e-3, gt=0.0, description="Global and local critic learning rate (paper).")
    batch_size: int = Field(
        default=64, ge=1, le=MAX_MINIBATCH,
        description="Minibatch size in transitions (ours, for CPU speed; paper 512, see --preset paper).",
    )
    buffer_size: int = Field(default=1_000_000, ge=1, description="Replay capacity in transitions (paper).")
    actor_hidden: list[LayerWidth] = Field(
        default_factory=lambda: [256, 128], min_length=1, max_length=MAX_LAYERS, description="Actor MLP widths (paper)."
    )
    critic_hidden: list[LayerWidth] = Field(
        default_factory=lambda: [256, 128], min_length=1, max_length=MAX_LAYERS, description="Critic MLP widths (ours)."
    )
    embed_dim: int = Field(default=64, ge=1, le=MAX_LAYER_WIDTH, description="Embedding size d_z (ours).")
    max_grad_norm: float | None = Field(default=10.0, gt=0.0, description="Gradient norm clip; null disables it (ours).")
    own_velocity: bool | None = Field(
        default=None,
        description=(
            "Let the encoder read the drone's own velocity. Null (the default) reads it exactly when it is state: under "
            "`double_integrator` dynamics or a command latency; under first-order dynamics it is only the last command "
            "and stays hidden (ours)."
        ),
    )
    slot_fine_gain: float = Field(
        default=10.0,
        gt=0.0,
        description=(
            "Gain g of the fine copy of the slot offset the encoder reads, g·x / max(1, ‖g·x‖) with x the offset over "
            "the position scale: exact within position_scale / g of the slot, where stopping is decided (ours)."
        ),
    )
    action_penalty: float = Field(
        default=1e-3, ge=0.0, description="Weight of the squared pre-squash actor output in the actor loss (ours)."
    )
    shaping: ShapingSpec = Field(
        default_factory=lambda: ShapingSpec(),
        description="Potential-based shaping of the rewards the critics learn from (ours; zero gains disable it).",
    )
    target_noise: float = Field(
        default=0.1,
        ge=0.0,
        description=(
            "Std of the Gaussian noise on the target policy's actions in the TD targets, a fraction of v_max "
            "(target policy smoothing as in TD3, ours; 0 is plain MADDPG)."
        ),
    )
    target_noise_clip: float = Field(
        default=0.25, ge=0.0, description="That noise is clipped to ± this fraction of v_max per axis (ours)."
    )
    critic_lookahead: list[Literal["slot", "neighbours"]] = Field(
        default_factory=lambda: ["slot", "neighbours"],
        description=(
            "Action-dependent features the critics read beside each action, exact or nearly so under first-order "
            "dynamics: `slot`, the slot offset one step ahead, x − dt·a; `neighbours`, where the sensed neighbours "
            "will be relative to the drone, r + dt·(v_j − a), weighted by proximity within 2·d_safe (ours; [] for none)."
        ),
    )
    shared_encoder: bool = Field(
        default=True,
        description="One encoder feeds actor and critics, trained by the critic loss (ours; false: separate encoders).",
    )

    def reads_own_velocity(self, drone: DroneSpec) -> bool:
        """Whether the encoder reads the own velocity for drones of ``drone``'s dynamics."""
        return drone.velocity_is_state if self.own_velocity is None else self.own_velocity

    @model_validator(mode="after")
    def _lookahead_once(self) -> _OffPolicySpec:
        if len(set(self.critic_lookahead)) != len(self.critic_lookahead):
            raise ValueError(f"critic_lookahead {self.critic_lookahead} repeats an entry; give each part once")
        return self


class LdeMaddpgSpec(_OffPolicySpec):
    """LDE-MADDPG: GAT encoder, dual global/local critic (paper §III)."""

    kind: Literal["lde-maddpg"] = "lde-maddpg"
    gat_layers: int = Field(default=2, ge=1, le=8, description="Graph-attention layers L (ours).")
    gat_heads: int = Field(default=4, ge=1, le=16, description="Attention heads per layer (ours).")
    global_critic: Literal["set", "concat"] = Field(default="set", description="`set` works for any N (ours); `concat` is paper eq. 11–12.")
    beta: float = Field(default=0.3, ge=0.0, description="Weight β of the local critic in the actor gradient (paper eq. 22).")
    lam: float = Field(default=1.0, ge=0.0, description="Weight λ of the local critic loss (ours, eq. 3).")
    local_reward: Literal["own", "shared"] = Field(
        default="own",
        description=(
            "Reward r_i the local critic learns from: `own` replaces the shared global term by the drone's own share "
            "w_g·‖p_i − slot_i‖/L (the drone totals are unchanged), `shared` keeps the task's r_i (docs/task.md#reward) with the 1/N mean (ours)."
        ),
    )


class GatMaddpgSpec(LdeMaddpgSpec):
    """GAT-MADDPG: the GAT encoder with the global critic only (β = 0, λ = 0)."""

    kind: Literal["gat-maddpg"] = "gat-maddpg"  # type: ignore[assignment]
    beta: float = Field(default=0.0, ge=0.0, le=0.0, description="No local critic: β is 0.")
    lam: float = Field(default=0.0, ge=0.0, le=0.0, description="No local critic: λ is 0.")
    local_reward: Literal["shared"] = Field(  # type: ignore[assignment]
        default="shared", description="No local critic: the replay keeps the task's r_i (docs/task.md#reward)."
    )


class MaddpgSpec(_OffPolicySpec):
    """MADDPG: padded flat observation, MLP encoder, one concat global critic."""

    kind: Literal["maddpg"] = "maddpg"


AlgorithmSpec = Annotated[
    LdeMaddpgSpec | GatMaddpgSpec | MaddpgSpec | MappoSpec | IppoSpec | TarmacSpec | ComaSpec | QmixSpec | VdnSpec | RomaSpec,
    Field(discriminator="kind"),
]

ALGORITHM_SPECS: dict[str, type[SpecModel]] = {
    model.model_fields["kind"].default: model
    for model in (
        LdeMaddpgSpec, GatMaddpgSpec, MaddpgSpec, MappoSpec, IppoSpec, TarmacSpec, ComaSpec, QmixSpec, VdnSpec, RomaSpec
    )
}
"""Every learner's spec model by its ``kind``: the one list of algorithm names (``--algo``, specs, registry)."""
ALGORITHM_NAMES: tuple[str, ...] = tuple(ALGORITHM_SPECS)


class BudgetSpec(SpecModel):
    """How long to train: environment steps (per environment slot, summed over the batch) or episodes."""

    steps: int | None = Field(default=None, ge=1, description="Total environment steps (frames) over all parallel environments.")
    episodes: int | None = Field(default=None, ge=1, description="Total finished episodes over all parallel environments.")

    @model_validator(mode="after")
    def _one(self) -> BudgetSpec:
        if self.steps is not None and self.episodes is not None:
            raise ValueError("give `steps` or `episodes`, not both")
        return self


class TrainingSpec(SpecModel):
    """Loop settings of the trainer (all ours: the paper is silent on these).

    A *frame* is one environment step of one of the ``num_envs`` parallel
    environments; one batched step of the world is ``num_envs`` frames.
    """

    num_envs: int = Field(default=64, ge=1, le=MAX_BATCH, description="Parallel environments B in the batched world (ours).")
    warmup_steps: int = Field(default=2_000, ge=0, description="Frames of uniform random actions before learning starts (ours).")
    updates_per_step: float = Field(
        default=4.0,
        gt=0.0,
        description="Gradient updates per batched environment step, i.e. update-to-data ratio × B; fractions accumulate (ours).",
    )
    noise_start: float = Field(
        default=0.3, ge=0.0, description="Gaussian exploration noise std at the start, as a fraction of v_max (ours)."
    )
    noise_end: float = Field(default=0.05, ge=0.0, description="Noise std after decay, fraction of v_max (ours).")
    random_action_prob: float = Field(
        default=0.1,
        ge=0.0,
        le=1.0,
        description=(
            "After warm-up, the chance that a drone's noisy action is replaced by a uniform one from the whole action "
            "space, so the critic sees slow commands where the actor flies fast (ours)."
        ),
    )
    noise_decay_steps: int = Field(default=120_000, ge=1, description="Frames over which the noise decays linearly (ours).")
    eval_every: int = Field(default=15_000, ge=1, description="Frames between held-out evaluations (ours).")
    eval_episodes: int = Field(
        default=100,
        ge=1,
        le=MAX_BATCH,
        description=(
            "Episodes per held-out evaluation, run as one batch; as many as `ldectl eval` flies by default, so `best` "
            "is picked as precisely as it is later reported (ours)."
        ),
    )
    eval_seed: int = Field(
        default=1_000_000,
        ge=0,
        description=(
            "Held-out evaluation i uses episode seed eval_seed + i; below train_seed_offset, so never a training seed (ours)."
        ),
    )
    checkpoint_every: int = Field(default=40_000, ge=1, description="Frames between `last` checkpoints (ours).")
    log_every: int = Field(
        default=5_000, ge=1, description="Frames between `update` records (mean losses) in metrics.jsonl (ours)."
    )
    keep_checkpoints: int = Field(
        default=2,
        ge=1,
        description="Newest checkpoint files kept besides `best`; older ones are pruned once a new one verifies (ours).",
    )
    keep_replay: bool = Field(
        default=False,
        description=(
            "Keep the replay segments when the run finishes, so that extending it (`--resume RUN --steps MORE`) goes on "
            "with exactly the buffer it had; by default they are removed, and an extended run refills an empty buffer "
            "from its policy. An unfinished run always keeps them, for exact resume (ours)."
        ),
    )
    replay_compression: Literal[
        "none", "lzf", "gzip-1", "gzip-2", "gzip-3", "gzip-4", "gzip-5", "gzip-6", "gzip-7", "gzip-8", "gzip-9"
    ] = Field(
        default="gzip-1",
        description=(
            "How replay segments are written: as they are, or chunked and compressed with lzf or gzip at level 1 "
            "(fastest) to 9 (smallest); gzip is readable by every HDF5 tool, lzf only by h5py (ours: gzip-1, which "
            "stores a default run's segments in about a quarter of the space, see docs/run-folder.md)."
        ),
    )
    held_out_formations: list[str | FormationSpec] = Field(
        default_factory=list,
        max_length=32,
        description=(
            "Formations (names, paths or inline) each held-out evaluation also flies, on the experiment's `scenario`, "
            "reported per formation as `held_out` records in metrics.jsonl; `best` is still picked on the distribution "
            "trained on (ours: none)."
        ),
    )
    train_seed_offset: int = Field(
        default=2**40,
        ge=0,
        description="Training episode k of an experiment with seed s uses episode seed train_seed_offset + s·2^32 + k (ours).",
    )

    @model_validator(mode="after")
    def _seeds_apart(self) -> TrainingSpec:
        if self.eval_seed + self.eval_episodes > self.train_seed_offset:
            raise ValueError(
                f"eval seeds {self.eval_seed}..{self.eval_seed + self.eval_episodes - 1} reach train_seed_offset "
                f"{self.train_seed_offset}; lower eval_seed or raise train_seed_offset"
            )
        return self


class ExperimentSpec(VersionedSpec):
    """A training experiment: scenario, formation, algorithm, budget, seed."""

    name: str | None = Field(
        default=None,
        description="Label for the run (`--name` overrides): 1-128 characters from A-Z a-z 0-9 . _ -, not a run id.",
    )
    scenario: str | ScenarioSpec = Field(default="s7", description="Shipped scenario name, a path to a YAML file, or an inline scenario.")
    formation: str | FormationSpec = Field(default="diamond-9", description="Shipped formation name, a path, or an inline formation.")
    formations: FormationMixSpec | None = Field(
        default=None,
        description=(
            "Train on several formations and swarm sizes, one drawn per episode and environment (docs/swarm-sizes.md); "
            "`formation` stays the run's reference formation (what `eval RUN` flies without --formation). Null: "
            "`formation` alone (ours)."
        ),
    )
    scenarios: ScenarioMixSpec | None = Field(
        default=None,
        description=(
            "Train on several scenarios, one drawn per episode and environment; they must agree on everything but "
            "their obstacles with `scenario`, which stays the reference scenario. Null: `scenario` alone (ours)."
        ),
    )
    algorithm: AlgorithmSpec = Field(default_factory=LdeMaddpgSpec, description="Algorithm and its hyperparameters.")
    budget: BudgetSpec = Field(
        default_factory=lambda: BudgetSpec(steps=150_000),
        description=(
            "Training budget; the default fits about 10 minutes on 2 CPU cores (ours; paper: 200 episodes, see --preset paper)."
        ),
    )
    training: TrainingSpec = Field(default_factory=TrainingSpec, description="Trainer loop settings.")
    seed: int = Field(default=0, ge=0, description="Seed of everything random in training.")
    device: Literal["auto", "cpu", "cuda"] = Field(default="auto", description="Where tensors live; auto picks CUDA when present.")

    @field_validator("name")
    @classmethod
    def _run_label(cls, name: str | None) -> str | None:
        # the name becomes the run's label: the rule `train --name` applies, so `validate` refuses what train would
        if name is not None and (problem := label_problem(name)) is not None:
            raise ValueError(f"name {problem}; {LABEL_RULE}")
        return name

    @model_validator(mode="after")
    def _training_seeds_fit(self) -> ExperimentSpec:
        last = self.training.train_seed_offset + (self.seed + 1) * SEEDS_PER_EXPERIMENT - 1
        if last > SEED_MAX:
            raise FieldError(
                "seed",
                f"seed {self.seed} with train_seed_offset {self.training.train_seed_offset} gives training episode seeds "
                f"past 2^63 - 1; use a smaller seed or train_seed_offset",
            )
        return self
