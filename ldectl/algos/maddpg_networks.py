"""The networks of one MADDPG-family learner (one member of a group), built from its spec.

:func:`build_member_networks` draws one member's online networks from its
seed, exactly as a single run of that seed does; :func:`build_policy` is the
policy alone, what an evaluation loads a checkpoint into.
"""

from __future__ import annotations

import torch
from torch import nn

from ldectl.nn.actor import ActionSpace, Actor, Policy
from ldectl.nn.critics import NEIGHBOUR_REACH, ConcatCritic, LocalCritic, Lookahead, SetCritic
from ldectl.nn.encoders import GATEncoder, MLPEncoder
from ldectl.nn.seeding import seeded
from ldectl.specs.experiment import LdeMaddpgSpec, MaddpgSpec
from ldectl.specs.scenario import DroneSpec, ObservationSpec

MaddpgFamilySpec = LdeMaddpgSpec | MaddpgSpec  # GatMaddpgSpec is an LdeMaddpgSpec
NETWORKS = ("policy", "critic_encoder", "global_critic", "local_critic")  # one member's online networks


def build_encoder(spec: MaddpgFamilySpec, observation: ObservationSpec, drone: DroneSpec) -> nn.Module:
    """The encoder the spec's algorithm uses: GAT for LDE-/GAT-MADDPG, the flat MLP for MADDPG; it reads the
    own velocity where ``drone``'s dynamics make it state (see ``own_velocity``)."""
    own_velocity = spec.reads_own_velocity(drone)
    if isinstance(spec, LdeMaddpgSpec):
        return GATEncoder(
            spec.embed_dim, layers=spec.gat_layers, heads=spec.gat_heads, own_velocity=own_velocity,
            fine_gain=spec.slot_fine_gain,
        )
    return MLPEncoder(
        spec.embed_dim, observation.max_neighbours, observation.max_obstacles, own_velocity=own_velocity,
        fine_gain=spec.slot_fine_gain,
    )


def build_policy(
    spec: MaddpgFamilySpec, drone: DroneSpec, observation: ObservationSpec, device: torch.device | str = "cpu"
) -> Policy:
    """A fresh policy of the spec's shape; load a checkpoint's ``policy`` state into it to evaluate."""
    actor = Actor(spec.embed_dim, spec.actor_hidden, ActionSpace.from_drone(drone))
    return Policy(build_encoder(spec, observation, drone), actor).to(device)


def lookahead_of(spec: MaddpgFamilySpec, drone: DroneSpec, observation: ObservationSpec, dt: float) -> Lookahead:
    """The critics' lookahead features the spec asks for, with the scenario's time step and scales."""
    return Lookahead(
        parts=tuple(spec.critic_lookahead), dt=dt, position_scale=observation.position_scale,
        velocity_scale=observation.velocity_scale, fine_gain=spec.slot_fine_gain,
        reach=NEIGHBOUR_REACH * drone.safe_distance,
    )


def build_member_networks(
    spec: MaddpgFamilySpec, drone: DroneSpec, observation: ObservationSpec, num_agents: int, *, seed: int | None, dt: float,
) -> dict[str, nn.Module | None]:
    """One member's plain online networks (:data:`NETWORKS`), drawn on the CPU.

    With ``seed`` the initial weights come from ``torch.manual_seed(seed)``
    without touching the global RNG; without it, from the global RNG. Weights
    are drawn on the CPU, so a seed gives the same network on every device.
    """
    with seeded(seed):
        policy = build_policy(spec, drone, observation)
        critic_encoder = None if spec.shared_encoder else build_encoder(spec, observation, drone)
        dims, scale, hidden = drone.action_dims, drone.v_max, spec.critic_hidden
        extra = lookahead_of(spec, drone, observation, dt).dims
        if isinstance(spec, MaddpgSpec) or spec.global_critic == "concat":
            global_critic: nn.Module = ConcatCritic(spec.embed_dim, dims, hidden, scale, num_agents, extra)
        else:
            global_critic = SetCritic(spec.embed_dim, dims, hidden, scale, extra)
        with_local = spec.kind == "lde-maddpg"
        local_critic = LocalCritic(spec.embed_dim, dims, hidden, scale, extra) if with_local else None
    return {"policy": policy, "critic_encoder": critic_encoder, "global_critic": global_critic, "local_critic": local_critic}
