"""Defaults quoted outside the spec models: in signatures, help texts and docstrings.

Nothing here is a value of its own. Each name reads the field that owns the
default, so changing it in its model changes every place that quotes it.
"""

from __future__ import annotations

from typing import Any, get_args

from pydantic import BaseModel

from ldectl.specs.experiment import ExperimentSpec, TrainingSpec


def field_default(model: type[BaseModel], name: str) -> Any:
    """The default of field ``name`` of ``model`` (a default factory is called)."""
    return model.model_fields[name].get_default(call_default_factory=True)


DEFAULT_SCENARIO: str = field_default(ExperimentSpec, "scenario")
"""The scenario an experiment trains on, and what ``eval`` and the environments fly, unless told otherwise."""
DEFAULT_FORMATION: str = field_default(ExperimentSpec, "formation")
"""The formation that goes with :data:`DEFAULT_SCENARIO`."""
DEFAULT_EVAL_EPISODES: int = field_default(TrainingSpec, "eval_episodes")
"""Episodes of an evaluation: the held-out ones during training and ``ldectl eval``'s default are the same count."""
DEFAULT_DEVICE: str = field_default(ExperimentSpec, "device")
"""Where tensors live unless told otherwise."""
DEVICE_CHOICES: tuple[str, ...] = get_args(ExperimentSpec.model_fields["device"].annotation)
"""The devices a spec or the command line may name."""
