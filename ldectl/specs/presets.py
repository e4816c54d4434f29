"""Named hyperparameter sets for `ldectl train --preset NAME`: plain functions from spec to spec.

:data:`PRESETS` maps each ``--preset`` name to its function. A preset returns
a new, validated experiment; it never touches the scenario or formation.
"""

from __future__ import annotations

from collections.abc import Callable

from pydantic import ValidationError

from ldectl.errors import SpecError
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.loading import validation_error

PAPER_TABLE_2 = {"batch_size": 512, "gamma": 0.95, "tau": 0.01, "lr_actor": 1e-4, "lr_critic": 1e-3, "buffer_size": 1_000_000}
"""The paper's table 2 hyperparameters."""

OUR_DEPARTURES_OFF = {
    "global_critic": "concat",
    "own_velocity": True,
    "local_reward": "shared",
    "shaping": {"far_gain": 0.0, "near_gain": 0.0},
    "target_noise": 0.0,
    "critic_lookahead": [],
    "action_penalty": 0.0,
    "max_grad_norm": None,
}
"""Algorithm fields that switch off every departure of ours the paper does not have (where the kind has the field)."""


def paper_preset(spec: ExperimentSpec) -> ExperimentSpec:
    """The method as the paper wrote it: table 2 exactly, and none of our departures.

    Table 2: 200 episodes, batch 512, γ 0.95, τ 0.01, learning rates 1e-4 /
    1e-3, replay 1e6. It gives no parallelism and no update ratio; the preset
    trains one environment with one update per environment step, the MADDPG
    convention (ours), and no uniform-action mixing. Our departures are
    switched off where the learner has them (:data:`OUR_DEPARTURES_OFF`): the
    concat global critic of eq. 11–12, the own velocity in the encoder's input (eq. 6), the shared 1/N local reward, no
    progress shaping, no target smoothing, no critic lookahead, no actor
    penalty, no gradient clipping. Scenario and formation are unchanged.
    """
    fields = type(spec.algorithm).model_fields
    off = {key: value for key, value in OUR_DEPARTURES_OFF.items() if key in fields}
    if "shaping" in off:
        off["shaping"] = spec.algorithm.shaping.model_copy(update=off["shaping"])  # type: ignore[attr-defined]
    if getattr(spec.algorithm, "kind", None) == "gat-maddpg":
        off.pop("local_reward", None)  # fixed to shared already
    algorithm = spec.algorithm.model_copy(update={**PAPER_TABLE_2, **off})
    training = spec.training.model_copy(update={"num_envs": 1, "updates_per_step": 1.0, "random_action_prob": 0.0})
    return revalidate(spec, "--preset paper", algorithm=algorithm, training=training, budget=BudgetSpec(episodes=200))


PRESETS: dict[str, Callable[[ExperimentSpec], ExperimentSpec]] = {"paper": paper_preset}


def revalidate(spec: ExperimentSpec, where: str, **changes: object) -> ExperimentSpec:
    """``spec`` with ``changes``, validated again as a whole (a change can break a cross-field rule)."""
    data = spec.model_dump(mode="python")
    for key, value in changes.items():
        data[key] = value.model_dump(mode="python") if hasattr(value, "model_dump") else value
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, where) from None
    except (TypeError, ValueError) as exc:
        raise SpecError(where, "(top level)", str(exc)) from None
