"""Turning what the user names on ``ldectl eval`` into a policy and an evaluation.

``resolve_policy`` is the one place that knows where policies come from: for now
the classical controllers of ``algos.controllers``; trained runs of the registry
plug in here later (a run id or label resolves to the run's restored actor).
``evaluate_named`` settles the command line's options (``--scenario`` versus
``--random``, defaults taken from the experiment spec, so ``eval`` flies what
``train`` trains on) and calls :func:`~ldectl.evaluation.runner.evaluate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel

from ldectl.errors import UsageError
from ldectl.evaluation.runner import EvalResult, Policy, ProgressCallback, evaluate
from ldectl.specs import load_scenario
from ldectl.specs.defaults import DEFAULT_EVAL_EPISODES, DEFAULT_FORMATION, DEFAULT_SCENARIO

DEFAULT_EPISODES = DEFAULT_EVAL_EPISODES
RANDOM_SCENARIO = "random"


@dataclass
class ResolvedPolicy:
    """A policy ready to fly, with the labels its results carry."""

    policy: Policy
    label: str
    run_id: str | None = None
    run: Any = None  # the registry Run a trained policy comes from
    experiment: Any = None  # that run's ExperimentSpec (its scenario and formation are eval's defaults)


def controller_names() -> list[str]:
    """Names of the classical controllers, sorted."""
    return sorted(_controllers())


def _controllers() -> dict[str, Any]:
    from ldectl.algos.controllers import CONTROLLERS

    return CONTROLLERS


def resolve_policy(
    name: str,
    scenario: BaseModel | None,
    *,
    device: str | torch.device = "cpu",
    registry: Path | str | None = None,
    checkpoint: str = "best",
) -> ResolvedPolicy:
    """The policy ``name`` refers to: a controller built for ``scenario`` (its scales and
    limits), else the run (id or label) of ``registry`` whose ``checkpoint`` (``best``
    or ``last``) holds a trained policy, rebuilt from the spec stored in the checkpoint.

    Raises:
        RunNotFoundError: nothing of that name exists.
        CheckpointError: the run's checkpoint is missing or damaged.
    """
    controllers = _controllers()
    if name in controllers:
        return ResolvedPolicy(policy=controllers[name](scenario), label=name)
    from ldectl.envs.building import resolve_device
    from ldectl.training.trainer import resolve_run_policy

    policy, experiment, run = resolve_run_policy(
        name, registry=registry, checkpoint=checkpoint, device=resolve_device(device), controllers=sorted(controllers)
    )
    label = run.manifest.get("name") or experiment.algorithm.kind
    return ResolvedPolicy(policy=policy, label=label, run_id=run.id, run=run, experiment=experiment)


def evaluate_named(
    name: str,
    *,
    scenario: str | None = None,
    random: int | None = None,
    formation: str | None = None,
    episodes: int | None = None,
    seed: int = 0,
    device: str = "auto",
    save_trajectories: Path | None = None,
    progress: ProgressCallback | None = None,
    registry: Path | str | None = None,
    checkpoint: str = "best",
    record: bool = False,
) -> EvalResult:
    """``ldectl eval NAME``: resolve the options, the scenario and the policy, then evaluate.

    ``random=N`` flies the shipped ``random`` scenario for N episodes (one seeded
    layout per episode) and excludes ``scenario``; without either, the
    experiment's default scenario is flown (for a run: the run's own scenario
    and formation). With ``record``, a run's per-episode records are stored
    under the run (``evals/<eval_id>.h5``) and listed in its manifest.

    Raises:
        UsageError: ``scenario`` and ``random`` together, or ``random`` and a
            different ``episodes``.
        RunNotFoundError: unknown policy name.
        SpecError: bad scenario, formation, device or counts.
    """
    if scenario is not None and random is not None:
        raise UsageError("--scenario and --random exclude each other", "eval", "give one of them")
    trained = None
    if name not in _controllers():
        trained = resolve_policy(name, None, device=device, registry=registry, checkpoint=checkpoint)
    if random is not None:
        if random < 1:
            raise UsageError(f"--random {random}", "eval", "ask for at least one random scenario")
        if episodes is not None and episodes != random:
            raise UsageError(
                f"--random {random} with --episodes {episodes}", "eval", "--random N already sets N episodes; drop --episodes"
            )
        scenario_ref, episodes = RANDOM_SCENARIO, random
    else:
        scenario_ref = scenario or (trained.experiment.scenario if trained else DEFAULT_SCENARIO)
        episodes = DEFAULT_EPISODES if episodes is None else episodes
    resolved = trained or resolve_policy(name, load_scenario(scenario_ref), device=device)
    result = evaluate(
        resolved.policy,
        scenario_ref,
        formation or (trained.experiment.formation if trained else DEFAULT_FORMATION),
        episodes,
        seed,
        device=device,
        save_trajectories=save_trajectories,
        policy_name=resolved.label,
        run_id=resolved.run_id,
        progress=progress,
    )
    if record and resolved.run is not None:
        from ldectl.training.trainer import record_run_eval

        record_run_eval(resolved.run, result, random=random is not None, checkpoint=checkpoint)
    return result
