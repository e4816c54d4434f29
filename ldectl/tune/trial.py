"""One trial of a study: its experiment, its training as an ordinary run, pruning, and its objective.

A trial's experiment is the space's base with the sampled values set and
the frames budget of the space; it trains into the registry under the
label ``tune.<study>.t<number>`` (its run id is kept in the trial's
attributes, so a worker that finds the trial stale resumes that run
exactly). After each held-out evaluation the trial reports the score to
Optuna and stops as ``pruned`` when the pruner says so. A finished trial is
scored by the objective on its own seeded episodes (stored under the run
like any ``ldectl eval``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from ldectl.evaluation.policies import evaluate_named
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.presets import with_values
from ldectl.specs.resolve import TrainOverrides, inline_specs, resolve_experiment, switch_algorithm
from ldectl.specs.tune import ObjectiveSpec, TuneSpec
from ldectl.store.registry import Registry
from ldectl.training.run import train
from ldectl.tune.study import decode_params, trial_label, worker_identity

logger = logging.getLogger(__name__)


def base_experiment(spec: TuneSpec, algo: str, base_dir: Path | None) -> ExperimentSpec:
    """The space's base experiment for learner ``algo``, with scenario and formation inline."""
    if isinstance(spec.base, str):
        path = Path(spec.base)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        base = resolve_experiment(path, TrainOverrides(algo=algo))
    else:
        base = inline_specs(spec.base, base_dir=base_dir, where="tune base")
        if base.algorithm.kind != algo:
            base = base.model_copy(update={"algorithm": switch_algorithm(base.algorithm, algo)})
            base = ExperimentSpec.model_validate(base.model_dump(mode="python"))
    return base


def trial_experiment(base: ExperimentSpec, spec: TuneSpec, params: dict[str, Any], label: str) -> ExperimentSpec:
    """``base`` with the trial's values, its frames budget and its label."""
    experiment = with_values(base, decode_params(params), f"trial {label}")
    return experiment.model_copy(update={"budget": BudgetSpec(steps=spec.budget.frames_per_trial), "name": label})


def objective_score(run_id: str, objective: ObjectiveSpec, registry: Registry, device: str) -> tuple[float, dict[str, float]]:
    """The objective of a trained run: the mean over scenarios of completion − collision, and each scenario's."""
    scores: dict[str, float] = {}
    plans: list[tuple[str, dict[str, Any]]]
    if objective.random is not None:
        plans = [(f"random-{objective.random}", {"random": objective.random})]
    elif objective.scenarios is None:
        plans = [("own", {"episodes": objective.episodes})]
    else:
        plans = [(s, {"scenario": s, "episodes": objective.episodes}) for s in objective.scenarios]
    for key, plan in plans:
        result = evaluate_named(run_id, **plan, seed=objective.seed, device=device, registry=registry.root,
                                checkpoint=objective.checkpoint, record=True)
        completion = result.metrics["completion_rate"]["mean"]
        collision = result.metrics["collision_rate"]["mean"]
        scores[key] = float(completion) - float(collision)
    return sum(scores.values()) / len(scores), scores


def run_trial(
    study: optuna.Study,
    frozen: FrozenTrial,
    *,
    spec: TuneSpec,
    base: ExperimentSpec,
    registry: Registry,
    device: str,
    should_stop: Callable[[], bool],
) -> str:
    """Train (or resume) trial ``frozen`` and tell the study how it ended; returns the run's status.

    A trial interrupted by ``should_stop`` stays RUNNING in the study (its run
    is checkpointed), so the next worker resumes it.
    """
    trial = optuna.trial.Trial(study, frozen._trial_id)  # the storage id of a trial another process may have asked
    label = trial_label(study.study_name, frozen.number)
    trial.set_user_attr("worker", worker_identity())

    def on_eval(frames: int, score: float) -> bool:
        trial.report(score, step=frames)
        return trial.should_prune()

    resume = frozen.user_attrs.get("run_id")
    if resume is not None:
        result = train(None, registry=registry, resume=resume, device=device, should_stop=should_stop, on_eval=on_eval)
    else:
        experiment = trial_experiment(base, spec, frozen.params, label)
        holder: dict[str, str] = {}

        def note_run(run_id: str) -> None:
            holder["run_id"] = run_id
            trial.set_user_attr("run_id", run_id)

        result = train(experiment, registry=registry, device=device, should_stop=should_stop, on_eval=on_eval, on_start=note_run)
    if result.status == "interrupted":
        return result.status
    if result.status == "pruned":
        study.tell(frozen.number, state=TrialState.PRUNED)
        return result.status
    value, scores = objective_score(result.run_id, spec.objective, registry, device)
    trial.set_user_attr("scores", scores)
    study.tell(frozen.number, value)
    return result.status
