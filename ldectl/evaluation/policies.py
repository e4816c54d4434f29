"""Turning what the user names on ``ldectl eval`` into a policy and an evaluation.

``resolve_policy`` is the one place that knows where policies come from: the
classical controllers of ``algos.controllers``, or a run of the registry (an
id or label), whose checkpoint holds the trained policy and the spec that
rebuilds it (:func:`load_policy`). ``evaluate_named`` settles the command line's options (``--scenario`` versus
``--random``, defaults taken from the experiment spec, so ``eval`` flies what
``train`` trains on), wraps the policy in a safety shield (``--shield cbf``)
and calls :func:`~ldectl.evaluation.runner.evaluate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from pydantic import BaseModel
from torch import nn

from ldectl.algos.cbf import SHIELDS
from ldectl.algos.controllers import CONTROLLERS
from ldectl.algos.registry import build_algorithm_policy
from ldectl.errors import CheckpointError, RunNotFoundError, SpecError, UsageError
from ldectl.evaluation.records import check_recordable, record_run_eval
from ldectl.evaluation.runner import EvalResult, Policy, ProgressCallback, evaluate
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.sim.types import Observation
from ldectl.specs import ExperimentSpec, load_scenario
from ldectl.specs.defaults import DEFAULT_EVAL_EPISODES, DEFAULT_FORMATION, DEFAULT_SCENARIO
from ldectl.specs.resolve import spec_from_text
from ldectl.store.checkpoint import TRAINING_CHECKPOINT, Checkpoint, load_checkpoint
from ldectl.store.registry import Registry, Run
from ldectl.store.state_tensors import join_state

DEFAULT_EPISODES = DEFAULT_EVAL_EPISODES
RANDOM_SCENARIO = "random"


@dataclass
class ResolvedPolicy:
    """A policy ready to fly, with the labels its results carry."""

    policy: Policy
    label: str
    run_id: str | None = None
    run: Run | None = None  # the registry Run a trained policy comes from
    experiment: ExperimentSpec | None = None  # that run's spec (its scenario and formation are eval's defaults)


def controller_names() -> list[str]:
    """Names of the classical controllers, sorted."""
    return sorted(CONTROLLERS)


def shield_names() -> list[str]:
    """Names of the safety shields (``--shield``, ``RUN+cbf``), sorted."""
    return sorted(SHIELDS)


def shielded(resolved: ResolvedPolicy, shield: str | None, scenario: BaseModel) -> ResolvedPolicy:
    """``resolved`` flown under the shield named ``shield`` (built for ``scenario``), or as it is for None.

    Raises:
        UsageError: an unknown shield name.
    """
    if shield is None:
        return resolved
    if shield not in SHIELDS:
        raise UsageError(f"unknown shield {shield!r}", "--shield", f"use one of: {', '.join(shield_names())}")
    label = f"{resolved.label}+{shield}"
    return ResolvedPolicy(policy=SHIELDS[shield](resolved.policy, scenario, name=label), label=label,
                          run_id=resolved.run_id, run=resolved.run, experiment=resolved.experiment)


def resolve_policy(
    name: str,
    scenario: BaseModel | None,
    *,
    device: str | torch.device = "cpu",
    registry: Path | str | None = None,
    checkpoint: str = "best",
) -> ResolvedPolicy:
    """The policy ``name`` refers to: a controller built for ``scenario`` (its scales and
    limits), else the run (id or label) of ``registry`` whose ``checkpoint`` (``best``,
    ``last`` or ``step_N``) holds a trained policy, rebuilt from the spec stored in the checkpoint.

    Raises:
        RunNotFoundError: nothing of that name exists.
        CheckpointError: the run's checkpoint is missing or damaged.
    """
    if name in CONTROLLERS:
        return ResolvedPolicy(policy=CONTROLLERS[name](scenario), label=name)
    policy, experiment, run = resolve_run_policy(
        name, registry=registry, checkpoint=checkpoint, device=resolve_device(device), controllers=controller_names()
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
    shield: str | None = None,
) -> EvalResult:
    """``ldectl eval NAME``: resolve the options, the scenario and the policy, then evaluate.

    ``random=N`` flies N episodes of a random scenario (one seeded layout per
    episode): the shipped ``random`` one, or the random scenario ``scenario``
    names (a fixed one is refused); without either, the experiment's default
    scenario is flown (for a run: the run's own scenario and formation).
    ``shield`` (``cbf``) flies the policy through that safety filter. With
    ``record``, a run's per-episode records are stored under the run
    (``evals/<eval_id>.h5``) and listed in its manifest.

    Raises:
        UsageError: a fixed ``scenario`` with ``random``, ``random`` and a
            different ``episodes``, or an unknown shield.
        RunNotFoundError: unknown policy name.
        SpecError: bad scenario, formation, device or counts.
    """
    if shield is not None and shield not in SHIELDS:
        raise UsageError(f"unknown shield {shield!r}", "--shield", f"use one of: {', '.join(shield_names())}")
    if scenario is not None and random is not None and getattr(load_scenario(scenario), "kind", None) != "random":
        raise UsageError(f"--scenario {scenario} is a fixed scenario and --random draws random layouts", "eval",
                         "give one of them, or with --random a random scenario such as random-dense")
    trained = None
    if name not in CONTROLLERS:
        trained = resolve_policy(name, None, device=device, registry=registry, checkpoint=checkpoint)
        if record and trained.run is not None:
            check_recordable(trained.run)
    if random is not None:
        if random < 1:
            raise UsageError(f"--random {random}", "eval", "ask for at least one random scenario")
        if episodes is not None and episodes != random:
            raise UsageError(
                f"--random {random} with --episodes {episodes}", "eval", "--random N already sets N episodes; drop --episodes"
            )
        scenario_ref, episodes = scenario or RANDOM_SCENARIO, random
    else:
        scenario_ref = scenario or (trained.experiment.scenario if trained else DEFAULT_SCENARIO)
        episodes = DEFAULT_EPISODES if episodes is None else episodes
    scenario_spec = load_scenario(scenario_ref)
    resolved = shielded(trained or resolve_policy(name, scenario_spec, device=device), shield, scenario_spec)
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
        record_run_eval(resolved.run, result, random=random is not None, checkpoint=checkpoint, shield=shield)
    return result


def load_policy(path: Path, *, device: str | torch.device = "cpu") -> tuple[nn.Module, ExperimentSpec, Checkpoint]:
    """The trained policy of a run's checkpoint, rebuilt from the spec stored inside it.

    Raises:
        CheckpointError: a damaged file, or not a training checkpoint.
    """
    checkpoint = load_checkpoint(path)
    where = str(path)
    if checkpoint.attrs.get("kind") != TRAINING_CHECKPOINT:
        kind = checkpoint.attrs.get("kind")
        raise CheckpointError(f"not a training checkpoint (kind {kind!r})", where, "pass a run's checkpoint")
    spec = spec_from_text(checkpoint.spec_text, where)
    policy = build_algorithm_policy(spec.algorithm, spec.scenario.drone, spec.scenario.observation, device)
    try:
        state = join_state(checkpoint.tensors, checkpoint.json_blobs["policy"])
        policy.load_state_dict(state, strict=True)
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(f"policy tensors do not fit the stored spec: {exc}", where, "retrain the run") from exc
    policy.eval()
    return policy.to(device), spec, checkpoint


def resolve_run_policy(
    name: str,
    *,
    registry: Path | str | None = None,
    checkpoint: str = "best",
    device: str | torch.device = "cpu",
    controllers: list[str] | None = None,
) -> tuple[RunPolicy, ExperimentSpec, Run]:
    """The policy of run ``name`` (id or label) at its ``best``, ``last`` or ``step_N`` checkpoint.

    Raises:
        RunNotFoundError: no such run (or no registry at all).
        CheckpointError: the checkpoint is missing, damaged or not a training checkpoint.
    """
    reg = Registry(registry)
    if not (reg.root / "FORMAT").is_file():
        known = f"controllers are {', '.join(controllers)}; " if controllers else ""
        raise RunNotFoundError(f"run or controller '{name}' not found", f"{known}no registry at {reg.root}",
                               "train a run first, or pass --registry DIR")
    run = reg.get(name)
    policy, spec, _ = load_policy(run.resolve_checkpoint(checkpoint), device=device)  # type: ignore[arg-type]
    return RunPolicy(policy, run.id), spec, run


class RunPolicy:
    """A run's trained policy as the evaluation runner flies it: checks the world it is attached to."""

    def __init__(self, policy: nn.Module, run_id: str) -> None:
        self.policy = policy
        self.name = run_id

    def attach(self, world: World) -> None:
        dims = self.policy.action_space.dims
        if world.action_dims != dims:
            raise SpecError(
                f"run {self.name} flies {dims}-D actions", f"the scenario's drones take {world.action_dims}-D actions",
                f"evaluate on a scenario with drone.action_dims: {dims}",
            )

    @torch.no_grad()
    def __call__(self, obs: Observation) -> torch.Tensor:
        return self.policy(obs)
