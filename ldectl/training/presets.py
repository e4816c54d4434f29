"""Building the experiment a `train` command asks for: config file, preset, then flags.

Order of precedence, lowest first: the :class:`ExperimentSpec` defaults, the
``--config`` file, ``--algo`` (a new algorithm kind keeps the config's shared
hyperparameters; β and λ restart from the new kind's defaults), a named
preset, then every other flag. A preset is a plain function
from spec to spec, kept in :data:`PRESETS` (keys are the ``--preset`` names).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import TypeAdapter, ValidationError

from ldectl.errors import SpecError, UsageError
from ldectl.specs.experiment import AlgorithmSpec, BudgetSpec, ExperimentSpec
from ldectl.specs.loading import load_experiment, validation_error

_algorithm_adapter: TypeAdapter[AlgorithmSpec] = TypeAdapter(AlgorithmSpec)


def paper_preset(spec: ExperimentSpec) -> ExperimentSpec:
    """Paper table 2, exactly: 200 episodes, batch 512, γ 0.95, τ 0.01, lrs 1e-4 / 1e-3, replay 1e6.

    Table 2 gives no parallelism and no update ratio; the preset trains one
    environment with one update per environment step, the MADDPG convention
    (ours). Everything else keeps the spec's values.
    """
    algorithm = spec.algorithm.model_copy(
        update={"batch_size": 512, "gamma": 0.95, "tau": 0.01, "lr_actor": 1e-4, "lr_critic": 1e-3, "buffer_size": 1_000_000}
    )
    training = spec.training.model_copy(update={"num_envs": 1, "updates_per_step": 1.0})
    return _revalidate(spec, algorithm=algorithm, training=training, budget=BudgetSpec(episodes=200))


PRESETS: dict[str, Callable[[ExperimentSpec], ExperimentSpec]] = {"paper": paper_preset}


@dataclass(frozen=True)
class TrainOverrides:
    """What the `train` flags say; ``None`` leaves the spec's value."""

    scenario: str | None = None
    formation: str | None = None
    algo: str | None = None
    seed: int | None = None
    steps: int | None = None
    episodes: int | None = None
    device: str | None = None
    name: str | None = None
    preset: str | None = None


def resolve_experiment(config: Path | None, overrides: TrainOverrides) -> ExperimentSpec:
    """The experiment to train: defaults ← config file ← --algo ← preset ← flags."""
    if overrides.steps is not None and overrides.episodes is not None:
        raise UsageError("--steps and --episodes both given", "train", "give one budget")
    spec = load_experiment(config) if config is not None else ExperimentSpec()
    if overrides.algo is not None and overrides.algo != spec.algorithm.kind:
        try:
            algorithm = _algorithm_adapter.validate_python(_switch_kind(spec.algorithm.model_dump(mode="python"), overrides.algo))
        except ValidationError:
            raise UsageError(
                f"unknown algorithm {overrides.algo!r}", "--algo", "use one of: lde-maddpg, gat-maddpg, maddpg"
            ) from None
        spec = _revalidate(spec, algorithm=algorithm)
    if overrides.preset is not None:
        if overrides.preset not in PRESETS:
            raise UsageError(f"unknown preset {overrides.preset!r}", "--preset", f"use one of: {', '.join(PRESETS)}")
        spec = PRESETS[overrides.preset](spec)
    changes: dict[str, object] = {}
    for field in ("scenario", "formation", "seed", "device", "name"):
        value = getattr(overrides, field)
        if value is not None:
            changes[field] = value
    if overrides.steps is not None:
        changes["budget"] = BudgetSpec(steps=overrides.steps)
    elif overrides.episodes is not None:
        changes["budget"] = BudgetSpec(episodes=overrides.episodes)
    return _revalidate(spec, **changes) if changes else spec


def _switch_kind(data: dict[str, object], kind: str) -> dict[str, object]:
    """The algorithm fields to keep when ``--algo`` changes the kind: the shared
    hyperparameters (and the GAT's shape between GAT kinds); β, λ and the local reward belong to the local
    critic, which GAT-MADDPG lacks (it fixes them), so they restart from the new kind's defaults."""
    from ldectl.specs.experiment import GatMaddpgSpec, LdeMaddpgSpec, MaddpgSpec

    models = {"lde-maddpg": LdeMaddpgSpec, "gat-maddpg": GatMaddpgSpec, "maddpg": MaddpgSpec}
    target = models.get(kind)
    if target is None:
        return {"kind": kind}
    keep = set(target.model_fields) - {"kind", "beta", "lam", "local_reward"}
    return {"kind": kind, **{k: v for k, v in data.items() if k in keep}}


def _revalidate(spec: ExperimentSpec, **changes: object) -> ExperimentSpec:
    """``spec`` with ``changes``, validated again as a whole (a flag can break a cross-field rule)."""
    data = spec.model_dump(mode="python")
    for key, value in changes.items():
        data[key] = value.model_dump(mode="python") if hasattr(value, "model_dump") else value
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, "train flags") from None
    except (TypeError, ValueError) as exc:
        raise SpecError("train flags", "(top level)", str(exc)) from None
