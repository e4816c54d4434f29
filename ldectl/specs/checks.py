"""Checks that need a scenario and a formation together (N is only known then)."""

from __future__ import annotations

import numpy as np

from ldectl.errors import SpecError
from ldectl.specs.formation import FormationSpec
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
