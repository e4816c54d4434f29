"""Batched torch simulator of drone swarms flying to a formation among moving spheres (docs/task.md, docs/metrics.md, docs/energy.md).

``World`` holds B environments as tensors with a leading environment dimension
and steps them together; observations follow :mod:`ldectl.sim.types`; metrics
follow docs/metrics.md (:data:`METRIC_KEYS`).
"""

from ldectl.sim.metrics import AGGREGATE_NAMES, METRIC_KEYS, RECORD_KEYS
from ldectl.sim.random_scenarios import random_obstacles, random_scenario, random_scenarios
from ldectl.sim.types import Observation
from ldectl.sim.world import StepResult, World

__all__ = [
    "AGGREGATE_NAMES",
    "METRIC_KEYS",
    "RECORD_KEYS",
    "Observation",
    "StepResult",
    "World",
    "random_obstacles",
    "random_scenario",
    "random_scenarios",
]
