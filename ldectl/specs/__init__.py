"""Declarative specs: pydantic models for formations, scenarios and experiments, YAML loading and name lookup.

Every default number of the task lives in one of these models (see docs/README.md);
shipped YAML files in ``ldectl/library`` are instances of them.
"""

from ldectl.specs.checks import check_pair
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.formation import FormationSpec, formation_adapter
from ldectl.specs.loading import load_experiment, load_file, load_formation, load_scenario, resolve_path, shipped_names
from ldectl.specs.scenario import FixedScenarioSpec, RandomScenarioSpec, ScenarioSpec, scenario_adapter

__all__ = [
    "ExperimentSpec",
    "FixedScenarioSpec",
    "FormationSpec",
    "RandomScenarioSpec",
    "ScenarioSpec",
    "check_pair",
    "formation_adapter",
    "load_experiment",
    "load_file",
    "load_formation",
    "load_scenario",
    "resolve_path",
    "scenario_adapter",
    "shipped_names",
]
