"""Seed groups in a registry: ``ldectl train --seeds 0-4`` and resuming a group.

Each seed of a group is its own run (its own spec with its seed, manifest,
metrics, checkpoints and replay), and every member's manifest records the
group: ``group = {"id": "group-<first run id>", "seeds": [...], "runs": [...]}``.
A family with a group loop (:data:`GROUP_LOOPS`, and a ``build_group`` in
its registry entry) trains the members together in one batched world with
stacked networks (:mod:`ldectl.training.group`); any other family trains them
one after another in this process, each exactly as ``--seed`` would.

Resuming: :func:`resume_group` takes a group id (its members that are not
finished) or a list of run ids, checks that they are one experiment and were
checkpointed at the same frame, and continues them together. A member can
also be resumed alone with ``--resume RUN_ID``: its checkpoints are a single
run's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from ldectl.algos.registry import algorithm_entry
from ldectl.errors import CheckpointError, RunNotFoundError, UsageError
from ldectl.sim.threads import ThreadChoice, current_choice
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.store.registry import Registry, Run
from ldectl.training.group import SeedGroup, check_group
from ldectl.training.lifecycle import TrainObserver
from ldectl.training.offpolicy_group import OffPolicyGroup
from ldectl.training.run import (
    TrainResult,
    finish_run,
    mark_failed,
    mark_resumed,
    mark_running,
    new_run_for,
    resume_point,
    stored_budget,
    train,
)

logger = logging.getLogger(__name__)

GROUP_LOOPS: dict[str, type[SeedGroup]] = {"off-policy": OffPolicyGroup}
"""Group loops by the training loop they batch (``AlgorithmEntry.loop``)."""
GROUP_PREFIX = "group-"


@dataclass
class GroupResult:
    """How a group ended; :meth:`to_json` is the `train --seeds --json` object (without schema_version)."""

    group_id: str
    status: str
    batched: bool
    runs: list[TrainResult]

    def to_json(self) -> dict[str, Any]:
        return {"group_id": self.group_id, "status": self.status, "batched": self.batched,
                "seeds": [r.seed for r in self.runs], "runs": [r.to_json() for r in self.runs]}


def group_loop_for(spec: ExperimentSpec) -> type[SeedGroup] | None:
    """The group loop that trains ``spec``'s seeds together, None when its family trains them one by one."""
    entry = algorithm_entry(spec.algorithm.kind)
    return GROUP_LOOPS.get(entry.loop) if entry.build_group is not None else None


def train_group(
    spec: ExperimentSpec,
    seeds: Sequence[int],
    *,
    registry: Registry,
    device: str | None = None,
    observer: TrainObserver | None = None,
    should_stop: Callable[[], bool] | None = None,
    threads: ThreadChoice | None = None,
) -> GroupResult:
    """Train ``spec`` once per seed into new runs of ``registry`` (see the module docstring)."""
    if not seeds:
        raise UsageError("--seeds names no seed", "command line", "give at least one seed")
    spec = inline_specs(spec)
    if spec.formations is not None or spec.scenarios is not None:  # before any run folder is made
        raise UsageError(
            "--seeds with formation or scenario mixes", "command line",
            "seed groups fly one formation and scenario: train a mix one seed at a time (--seed N)",
        )
    specs = [spec.model_copy(update={"seed": int(seed)}) for seed in seeds]
    runs = [new_run_for(registry, member) for member in specs]
    group = {"id": GROUP_PREFIX + runs[0].id, "seeds": [int(s) for s in seeds], "runs": [r.id for r in runs]}
    for run in runs:
        run.update_manifest(group=group)
    return _train(specs, runs, [None] * len(runs), group["id"], budget=None, device=device, observer=observer,
                  should_stop=should_stop, threads=threads)


def group_runs(registry: Registry, refs: Sequence[str]) -> tuple[str, list[Run]]:
    """The runs ``refs`` name: one group id (its members not yet finished), or run ids/labels.

    Raises:
        RunNotFoundError: an unknown group or run.
    """
    if len(refs) == 1 and refs[0].startswith(GROUP_PREFIX):
        members = [m for m in registry.list_runs() if (m.get("group") or {}).get("id") == refs[0]]
        if not members:
            raise RunNotFoundError(f"group {refs[0]!r} not found", str(registry.root), "list runs with `ldectl runs list`")
        open_members = [m for m in members if m.get("status") != "finished"]
        order = {run_id: i for i, run_id in enumerate((members[0].get("group") or {}).get("runs", []))}
        chosen = sorted(open_members or members, key=lambda m: order.get(m["run_id"], len(order)))
        return refs[0], [registry.get(m["run_id"]) for m in chosen]
    runs = [registry.get(ref) for ref in refs]
    ids = [r.id for r in runs]
    if len(set(ids)) != len(ids):
        raise UsageError(f"--resume names run {ids} more than once", "--resume", "give each run once")
    group_id = (runs[0].manifest.get("group") or {}).get("id") or GROUP_PREFIX + runs[0].id
    return group_id, runs


def resume_group(
    refs: Sequence[str],
    *,
    registry: Registry,
    budget: BudgetSpec | None = None,
    device: str | None = None,
    observer: TrainObserver | None = None,
    should_stop: Callable[[], bool] | None = None,
    threads: ThreadChoice | None = None,
) -> GroupResult:
    """Continue the runs ``refs`` names (:func:`group_runs`) together, each exactly where its last checkpoint left it.

    ``budget``, when given, is every member's new total budget.
    """
    group_id, runs = group_runs(registry, refs)
    points = [resume_point(run) for run in runs]
    specs = [spec for spec, _ in points]
    try:
        check_group(specs)
    except ValueError as exc:
        raise UsageError(f"the runs are not one group: {exc}", "--resume", "resume them one by one") from None
    checkpoints = [checkpoint for _, checkpoint in points]
    if any(c is None for c in checkpoints) and not all(c is None for c in checkpoints):
        started = [r.id for r, c in zip(runs, checkpoints, strict=True) if c is not None]
        raise CheckpointError(f"only runs {started} of the group have a checkpoint", "--resume", "resume them one by one")
    return _train(specs, runs, checkpoints, group_id, budget=budget, device=device, observer=observer,
                  should_stop=should_stop, threads=threads)


def _train(
    specs: list[ExperimentSpec], runs: list[Run], checkpoints: list[Any], group_id: str, *, budget: BudgetSpec | None,
    device: str | None, observer: TrainObserver | None, should_stop: Callable[[], bool] | None,
    threads: ThreadChoice | None,
) -> GroupResult:
    threads = threads or current_choice()
    loop = group_loop_for(specs[0])
    if loop is None:  # this family has no group learner: the seeds train one after another
        results: list[TrainResult] = []
        for run in runs:  # a member without a checkpoint starts from scratch (see train's resume)
            if results and results[-1].status != "finished":
                break  # stopped: the remaining members start when the group is resumed
            results.append(train(None, registry=run.registry, resume=run.id, budget=budget, device=device,
                                 observer=observer, should_stop=should_stop, threads=threads))
        status = "finished" if len(results) == len(runs) and all(r.status == "finished" for r in results) else "interrupted"
        return GroupResult(group_id, status, batched=False, runs=results)

    with ExitStack() as locks:
        for run in runs:  # every member's writer lock, before anything changes (see ldectl.store.writer_lock)
            locks.enter_context(run.writer_lock().acquire())
        group = _started(loop, specs, runs, checkpoints, budget=budget, device=device)
        notes = []
        for run, member in zip(runs, group.members, strict=True):
            mark_resumed(run, member.counters.frames)
            notes.append(mark_running(run, member, threads))
        try:
            statuses = group.train(should_stop=should_stop, observer=observer, threads=threads)
        except BaseException as exc:
            replacements = [mark_failed(run, exc) for run in runs]
            if replacements[0] is exc:
                raise
            raise replacements[0] from exc
        results = [finish_run(run, member, status, member_notes)
                   for run, member, status, member_notes in zip(runs, group.members, statuses, notes, strict=True)]
    status = "interrupted" if "interrupted" in statuses else "finished"
    return GroupResult(group_id, status, batched=True, runs=results)


def _started(
    loop: type[SeedGroup], specs: list[ExperimentSpec], runs: list[Run], checkpoints: list[Any], *,
    budget: BudgetSpec | None, device: str | None,
) -> SeedGroup:
    """The group loop, begun afresh or loaded from its members' checkpoints."""
    if checkpoints[0] is None:
        group = loop(specs, runs=runs, device=device, budget=budget)
        for member in group.members:
            member.discard_persistent()
        group.begin()
        return group
    total = budget or stored_budget(specs[0], checkpoints[0])
    options = [loop.member_loop.resume_options(c) for c in checkpoints]
    group = loop(specs, runs=runs, device=device, budget=total, member_options=options)
    group.load_states(checkpoints)
    return group
