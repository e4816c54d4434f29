"""Checks that need a scenario and a formation together (N is only known then), and the batch sizes they make."""

from __future__ import annotations

import numpy as np

from ldectl.errors import SpecError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FormationSpec
from ldectl.specs.limits import MAX_BATCH, MAX_TAPE_BYTES, MAX_TRAJECTORY_BYTES, MAX_WORLD_CELLS
from ldectl.specs.scenario import FixedScenarioSpec, ScenarioSpec


def check_pair(scenario: ScenarioSpec, formation: FormationSpec, where: str = "experiment") -> None:
    """Raise SpecError if this formation cannot be flown in this scenario."""
    offsets = formation.slot_offsets()
    if formation.min_slot_distance() < scenario.drone.collision_distance:
        raise SpecError(
            where,
            "formation",
            f"slots {formation.min_slot_distance():.3g} m apart are closer than the collision distance "
            f"{scenario.drone.collision_distance} m; raise spacing",
        )
    slots = np.asarray(scenario.goal) + offsets
    outside = ~scenario.airspace.contains(slots)
    if outside.any():
        k = int(np.argmax(outside))
        raise SpecError(
            where,
            "formation",
            f"slot {k} at {np.round(slots[k], 2).tolist()} lies outside the airspace; the formation does not fit "
            f"around goal {list(scenario.goal)}: shrink spacing or move the goal",
        )
    spawn = scenario.spawn_points(offsets)
    if not scenario.airspace.contains(spawn).all():
        raise SpecError(where, "spawn", f"the spawn grid for {formation.n_slots} drones leaves the airspace; move spawn.origin")
    if isinstance(scenario, FixedScenarioSpec):
        for k, ob in enumerate(scenario.obstacles):
            gap = np.linalg.norm(spawn - np.asarray(ob.position), axis=1) - ob.radius - scenario.drone.body_radius - scenario.spawn.jitter
            if (gap < 0).any():
                raise SpecError(where, f"obstacles.{k}", f"obstacle overlaps the spawn grid of {formation.n_slots} drones; move it")


MIXABLE_EXCLUDED = frozenset({"name", "description", "kind", "obstacles", "generator", "controllers"})
"""Scenario fields a mix's members may differ in; everything else (drone, sensing, episode, reward, goal, spawn,
airspace, energy, metrics) is the one world all environments of a batch share."""


def check_mixable(reference: ScenarioSpec, member: ScenarioSpec, where: str) -> None:
    """Raise SpecError if ``member`` differs from ``reference`` in anything but its obstacles (and labels).

    Environments of one batched world share their drones, sensing, episode clock, reward, goal and spawn;
    mixing those would make the batch several worlds, so it is refused rather than approximated.
    """
    if member is reference:
        return
    ref = reference.model_dump(mode="json", exclude=set(MIXABLE_EXCLUDED))
    got = member.model_dump(mode="json", exclude=set(MIXABLE_EXCLUDED))
    differ = sorted(key for key in ref.keys() | got.keys() if ref.get(key) != got.get(key))
    if differ:
        raise SpecError(
            where,
            ", ".join(differ),
            f"differs from the experiment's scenario {getattr(reference, 'name', None) or 'inline'!r}; scenarios of a "
            "mix may differ only in their obstacles: give every member the same "
            + ", ".join(differ),
        )


def obstacle_slots(scenario: ScenarioSpec) -> int:
    """M, the obstacle slots of a world of this scenario: its obstacles, or a random scenario's most."""
    return len(scenario.obstacles) if isinstance(scenario, FixedScenarioSpec) else scenario.generator.count_max


def check_batch(
    scenario: ScenarioSpec,
    formation: FormationSpec,
    batch: int,
    *,
    where: str,
    field: str,
    tape: bool = False,
    trajectories: bool = False,
) -> None:
    """Raise SpecError if ``batch`` environments of this pair would outgrow the bounds of :mod:`ldectl.specs.limits`.

    Always the world's own size, B·N·(N + M + 1) ≤ MAX_WORLD_CELLS; with
    ``tape`` also a training world's action tape, B·T·N·A float32; with
    ``trajectories`` the recorded trajectories of an evaluation. ``field``
    names what sets B (``training.num_envs``, ``--episodes``).
    """
    b, n, m = batch, formation.n_slots, obstacle_slots(scenario)
    steps = scenario.episode.max_steps
    cells = b * n * (n + m + 1)
    if b > MAX_BATCH or cells > MAX_WORLD_CELLS:
        raise SpecError(
            where, field,
            f"{b} environments of {n} drones and {m} obstacle slots exceed the batch limits ({MAX_BATCH} environments, "
            f"{MAX_WORLD_CELLS} of B·N·(N + M + 1); this is {cells}); lower {field}",
        )
    if tape and (size := b * steps * n * scenario.drone.action_dims * 4) > MAX_TAPE_BYTES:
        raise SpecError(
            where, field,
            f"{b} environments × {steps} steps × {n} drones need a {size / 2**30:.1f} GiB action tape, more than "
            f"{MAX_TAPE_BYTES / 2**30:.0f} GiB; lower {field} or shorten the episodes (t_max / dt)",
        )
    if trajectories and (size := (steps + 1) * b * (n * 26 + m * 12 + 4)) > MAX_TRAJECTORY_BYTES:
        raise SpecError(
            where, field,
            f"recording {b} episodes × {steps + 1} states of {n} drones needs {size / 2**30:.1f} GiB, more than "
            f"{MAX_TRAJECTORY_BYTES / 2**30:.0f} GiB; lower {field} or shorten the episodes",
        )


def check_training_batches(spec: ExperimentSpec, where: str) -> None:
    """The batch bounds of a training run: its ``num_envs`` world (with tape) and its held-out evaluation world.
    ``spec`` has its scenario and formation inline."""
    scenario, formation = spec.scenario, spec.formation
    if isinstance(scenario, str) or isinstance(formation, str):
        raise TypeError("check_training_batches needs the scenario and formation inline")
    t = spec.training
    check_batch(scenario, formation, t.num_envs, where=where, field="training.num_envs", tape=True)
    check_batch(scenario, formation, t.eval_episodes, where=where, field="training.eval_episodes")
    if spec.formations is not None or spec.scenarios is not None:
        # a mixed world is as large as its largest formation with its most obstacles
        formations = [f for m in spec.formations.members for f, _ in m.expand()] if spec.formations else [formation]
        scenarios = [m.scenario for m in spec.scenarios.members] if spec.scenarios else [scenario]
        if any(isinstance(x, str) for x in formations + scenarios):
            return
        largest = max(formations, key=lambda f: f.n_slots)
        busiest = max(scenarios, key=obstacle_slots)
        check_batch(busiest, largest, t.num_envs, where=where, field="training.num_envs", tape=True)
        check_batch(busiest, largest, t.eval_episodes, where=where, field="training.eval_episodes")


VARIABLE_N_LEARNERS = ("lde-maddpg", "gat-maddpg")
"""Learners that train on a padded world (formations of several sizes): every network takes any N, and the
update reads the drone mask."""
MIXING_LEARNERS = ("lde-maddpg", "gat-maddpg", "maddpg")
"""Learners whose loop (the off-policy loop) draws a formation and scenario per episode."""


def check_learner_takes_mix(spec: ExperimentSpec, where: str = "experiment") -> None:
    """Raise SpecError if the learner cannot train on the spec's mixes.

    Any mix needs the off-policy loop (:data:`MIXING_LEARNERS`); formations of several sizes also need a learner
    whose networks take any N and whose update masks padded drones (:data:`VARIABLE_N_LEARNERS` with the `set`
    global critic)."""
    if spec.formations is None and spec.scenarios is None:
        return
    kind = spec.algorithm.kind
    if kind not in MIXING_LEARNERS:
        raise SpecError(
            where, "algorithm.kind",
            f"{kind} trains in a loop that flies one formation and scenario; formation and scenario mixes train with "
            f"{', '.join(MIXING_LEARNERS)}: drop `formations`/`scenarios` or change the algorithm",
        )
    if spec.formations is None:
        return
    sizes = {f.n_slots for m in spec.formations.members for f, _ in m.expand() if not isinstance(f, str)}
    if len(sizes) <= 1:
        return
    if kind not in VARIABLE_N_LEARNERS:
        raise SpecError(
            where, "algorithm.kind",
            f"{kind} cannot train on formations of several sizes ({min(sizes)}–{max(sizes)} drones): its MLP encoder "
            f"and concat critic are built for one N; use {' or '.join(VARIABLE_N_LEARNERS)}, or formations of one size",
        )
    if getattr(spec.algorithm, "global_critic", "set") != "set":
        raise SpecError(
            where, "algorithm.global_critic",
            "the concat global critic is built for one N and cannot train on formations of several sizes; use "
            "global_critic: set",
        )
