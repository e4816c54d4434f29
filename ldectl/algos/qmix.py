"""QMIX and VDN (Rashid et al. 2018; Sunehag et al. 2018): shared per-drone utilities over the discrete
velocity set, mixed monotonically from the global state (QMIX) or summed (VDN).

The update is :class:`~ldectl.algos.value_decomposition.ValueDecomposition`'s;
this module builds its parts from a :class:`~ldectl.specs.valuebased.QmixSpec`
or :class:`~ldectl.specs.valuebased.VdnSpec`, and the greedy policy that
evaluations restore from a checkpoint.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ldectl.algos.value_decomposition import ValueDecomposition
from ldectl.errors import SpecError
from ldectl.nn.actor import ActionSpace
from ldectl.nn.critics import NEIGHBOUR_REACH
from ldectl.nn.discrete import VelocityTable
from ldectl.nn.mixers import QMixer, VDNMixer
from ldectl.nn.seeding import seeded
from ldectl.nn.utilities import ActionLookahead, GreedyPolicy, UtilityNetwork, build_utility_encoder
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, ObservationSpec, ScenarioSpec
from ldectl.specs.valuebased import QmixSpec, RomaSpec, VdnSpec

ValueSpec = QmixSpec | VdnSpec | RomaSpec


def velocity_table(spec: ValueSpec, drone: DroneSpec) -> VelocityTable:
    """The discrete velocity set of ``spec`` for ``drone``.

    The table itself depends on neither the time step nor the arrival radius;
    those only decide whether the slowest speed can stop inside the arrival
    ball, which :func:`check_velocity_set` checks against the scenario being
    trained (a policy restored for evaluation may fly any scenario).
    """
    return VelocityTable(spec.actions, drone, dt=0.0, arrival_radius=math.inf)


def check_velocity_set(spec: ValueSpec, scenario: ScenarioSpec) -> None:
    """Raise SpecError unless ``spec``'s velocity set fits ``scenario``'s drones, time step and arrival ball."""
    try:
        VelocityTable(spec.actions, scenario.drone, dt=scenario.episode.dt, arrival_radius=scenario.reward.arrival_radius)
    except ValueError as exc:
        raise SpecError(str(exc), "algorithm.actions.speeds", "change the speeds of the discrete velocity set") from None


def build_lookahead(
    spec: ValueSpec, drone: DroneSpec, observation: ObservationSpec, table: VelocityTable, dt: float | None
) -> ActionLookahead | None:
    """The per-action lookahead of ``spec.utility_lookahead`` (None without parts). ``dt`` None (a policy
    about to load a checkpoint, which carries the time step it was trained with) takes the default time step."""
    if not spec.utility_lookahead:
        return None
    return ActionLookahead(
        table.table, spec.utility_lookahead, dt=dt if dt is not None else EpisodeSpec().dt,
        position_scale=observation.position_scale, velocity_scale=observation.velocity_scale,
        fine_gain=spec.slot_fine_gain, reach=NEIGHBOUR_REACH * drone.safe_distance,
    )


def build_encoder(spec: ValueSpec, observation: ObservationSpec) -> nn.Module:
    """The observation encoder of ``spec.encoder``."""
    return build_utility_encoder(
        spec.encoder, spec.embed_dim, gat_layers=spec.gat_layers, gat_heads=spec.gat_heads, own_velocity=spec.own_velocity,
        fine_gain=spec.slot_fine_gain, max_neighbours=observation.max_neighbours, max_obstacles=observation.max_obstacles,
    )


def build_value_policy(
    spec: QmixSpec | VdnSpec, drone: DroneSpec, observation: ObservationSpec, device: torch.device | str = "cpu",
    *, dt: float | None = None,
) -> GreedyPolicy:
    """A fresh greedy policy of the spec's shape, to load a checkpoint's ``policy`` state into."""
    table = velocity_table(spec, drone)
    utility = UtilityNetwork(build_encoder(spec, observation), spec.embed_dim, spec.utility_hidden, table.size,
                             build_lookahead(spec, drone, observation, table, dt))
    return GreedyPolicy(utility, table, ActionSpace.from_drone(drone)).to(device)


def build_mixer(spec: ValueSpec) -> nn.Module:
    """QMIX's monotonic mixer, or VDN's sum."""
    if isinstance(spec, VdnSpec):
        return VDNMixer()
    return QMixer(spec.mixing_embed_dim, spec.hypernet_embed, spec.state_embed)


def build_qmix(
    spec: QmixSpec | VdnSpec,
    drone: DroneSpec,
    observation: ObservationSpec,
    num_agents: int,
    device: torch.device | str = "cpu",
    *,
    seed: int | None = None,
    dt: float,
) -> ValueDecomposition:
    """The QMIX or VDN learner of ``spec``; the mixer works for any ``num_agents``, the time step ``dt``
    enters the utilities' lookahead only.

    With ``seed`` the initial weights come from ``torch.manual_seed(seed)``
    without touching the global RNG; weights are drawn on the CPU, so a seed
    gives the same networks on every device.
    """
    if num_agents < 1:
        raise ValueError(f"num_agents {num_agents} must be at least 1")
    with seeded(seed):
        policy = build_value_policy(spec, drone, observation, dt=dt)
        mixer = build_mixer(spec)
    return ValueDecomposition(
        kind=spec.kind, policy=policy.to(device), mixer=mixer.to(device), gamma=spec.gamma, lr=spec.lr,
        td_lambda=spec.td_lambda, double_q=spec.double_q, target_update_interval=spec.target_update_interval,
        max_grad_norm=spec.max_grad_norm, shaping=spec.shaping, position_scale=observation.position_scale,
        noise_seed=seed if seed is not None else 0,
    )
