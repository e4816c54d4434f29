"""Named hyperparameter sets for `ldectl train --preset NAME`: plain functions from spec to spec.

:data:`PRESETS` maps each ``--preset`` name to its function. A preset returns
a new, validated experiment; it never touches the scenario or formation.
"""

from __future__ import annotations

from collections.abc import Callable

from pydantic import ValidationError

from ldectl.errors import SpecError, UsageError
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec, LdeMaddpgSpec, MaddpgSpec
from ldectl.specs.loading import validation_error


def paper_preset(spec: ExperimentSpec) -> ExperimentSpec:
    """Paper table 2, exactly: 200 episodes, batch 512, γ 0.95, τ 0.01, lrs 1e-4 / 1e-3, replay 1e6.

    Table 2 gives no parallelism and no update ratio; the preset trains one
    environment with one update per environment step, the MADDPG convention
    (ours). Everything else keeps the spec's values. Table 2 is the MADDPG
    family's; for another learner the preset is refused (the paper gives no
    hyperparameters for its baselines).
    """
    if not isinstance(spec.algorithm, LdeMaddpgSpec | MaddpgSpec):  # GAT-MADDPG's spec is an LdeMaddpgSpec
        raise UsageError(
            f"--preset paper with --algo {spec.algorithm.kind}", "the paper's table 2 holds the MADDPG family's values only",
            "drop --preset; this learner's defaults come from its reference implementation",
        )
    algorithm = spec.algorithm.model_copy(
        update={"batch_size": 512, "gamma": 0.95, "tau": 0.01, "lr_actor": 1e-4, "lr_critic": 1e-3, "buffer_size": 1_000_000}
    )
    training = spec.training.model_copy(update={"num_envs": 1, "updates_per_step": 1.0})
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
