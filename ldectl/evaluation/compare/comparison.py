"""The comparison: every entry on the same episodes, assembled into the ``compare --json`` payload.

:func:`run_compare` is what ``ldectl compare`` calls: it resolves the
entries, settles the episode set (:func:`~.episode_sets.episodes_for`) and
runs :func:`compare` on it or, for ``--scenario all-paper``, one comparison
per scenario (:func:`compare_scenarios`). The payload's shape is in the
package docstring.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ldectl.errors import CheckpointError
from ldectl.evaluation.compare.backend import Backend, EntryResult, RunnerBackend, evaluate_entry
from ldectl.evaluation.compare.entries import Entry, resolve_with_baseline
from ldectl.evaluation.compare.episode_sets import CompareRequest, EpisodeSet, ScenarioSweep, episodes_for
from ldectl.evaluation.compare.payload import entry_payload, group_payload, paired_metrics, unique_labels
from ldectl.evaluation.compare.seed_groups import group_by_seed
from ldectl.evaluation.stats import N_BOOT
from ldectl.store.registry import Registry

Progress = Callable[[str], None]


def compare(
    refs: Sequence[str],
    episode_set: EpisodeSet,
    *,
    registry: Registry | None = None,
    baseline: str | None = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Evaluate ``refs`` (and ``baseline``) on ``episode_set``; the ``compare --json`` payload.

    Returns the payload in the package docstring. The baseline is evaluated
    like any entry and listed among the entries (appended if not given there).
    """
    backend = backend or RunnerBackend(registry)
    entries, baseline_entry = resolve_with_baseline(refs, baseline, registry, set(backend.controller_names()),
                                                    _shield_names(backend))
    return _compare_resolved(entries, baseline_entry, episode_set, backend, n_boot, progress)


def compare_scenarios(
    refs: Sequence[str],
    scenarios: Sequence[str],
    formation: str,
    episodes: int,
    seed: int,
    *,
    registry: Registry | None = None,
    baseline: str | None = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """One comparison per scenario (``--scenario all-paper``): ``{"scenarios": {name: payload}, ...}``."""
    backend = backend or RunnerBackend(registry)
    entries, baseline_entry = resolve_with_baseline(refs, baseline, registry, set(backend.controller_names()),
                                                    _shield_names(backend))
    sweep = ScenarioSweep(tuple(scenarios), formation, episodes, seed)
    return _compare_sweep(entries, baseline_entry, sweep, backend, n_boot, progress)


def run_compare(
    request: CompareRequest,
    *,
    registry: Registry | None = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fill in defaults (scenario and formation shared by the runs, else the experiment
    defaults; 100 episodes) and run :func:`compare` or, for ``all-paper``,
    :func:`compare_scenarios`."""
    backend = backend or RunnerBackend(registry)
    request.check_flags()
    entries, baseline_entry = resolve_with_baseline(request.refs, request.baseline, registry,
                                                    set(backend.controller_names()), _shield_names(backend))
    target = episodes_for(request, entries)
    if isinstance(target, ScenarioSweep):
        return _compare_sweep(entries, baseline_entry, target, backend, n_boot, progress)
    return _compare_resolved(entries, baseline_entry, target, backend, n_boot, progress)


def _compare_resolved(
    entries: Sequence[Entry],
    baseline_entry: Entry | None,
    episode_set: EpisodeSet,
    backend: Backend,
    n_boot: int,
    progress: Progress | None,
) -> dict[str, Any]:
    results: list[EntryResult] = []
    for entry in entries:
        if progress:
            progress(f"{episode_set.scenario}: {entry.label}")
        results.append(evaluate_entry(entry, episode_set, backend))
    _check_same_episodes(results, episode_set)

    payload: dict[str, Any] = {**episode_set.describe(), "entries": [entry_payload(r, n_boot) for r in results]}

    # seed groups, separately for each shield (a run and the same run shielded are different policies)
    grouped: list[tuple[str, list[EntryResult]]] = []
    for shield in dict.fromkeys(r.entry.shield for r in results if r.entry.run is not None):
        by_run = {r.entry.run_id: r for r in results if r.entry.run is not None and r.entry.shield == shield}
        for group in group_by_seed([r.entry.run for r in by_run.values()]):
            first = by_run[group[0].id].entry
            grouped.append((f"{first.algo}{first.suffix} ({len(group)} seeds)", [by_run[run.id] for run in group]))
    group_labels = unique_labels([label for label, _ in grouped])
    payload["groups"] = [
        group_payload(label, members, n_boot) for label, (_, members) in zip(group_labels, grouped, strict=True)
    ]

    if baseline_entry is not None:
        base = next(r for r in results if r.entry.key == baseline_entry.key)
        payload["baseline"] = base.entry.ref
        payload["paired"] = {r.entry.ref: paired_metrics(r.records, base.records, n_boot) for r in results if r is not base}
    return payload


def _shield_names(backend: Backend) -> set[str]:
    """The shields the backend can fly entries under (none for a backend that knows of no shields)."""
    names = getattr(backend, "shield_names", None)
    return set(names()) if callable(names) else set()


def _check_same_episodes(results: Sequence[EntryResult], episode_set: EpisodeSet) -> None:
    """Paired statistics need episode k to be the same episode for every entry: check the seeds."""
    expected = np.arange(episode_set.seed, episode_set.seed + episode_set.episodes)
    for result in results:
        where = result.entry.run_id or result.entry.ref
        fix = "delete that eval from the run's evals/ folder and manifest, or rerun `ldectl eval`"
        lengths = {np.asarray(v).size for v in result.records.values()}
        if lengths and lengths != {episode_set.episodes}:
            raise CheckpointError(
                f"the eval of {result.entry.label} holds {sorted(lengths)} values per metric, expected {episode_set.episodes}",
                where,
                fix,
            )
        if result.episode_seeds is not None and not np.array_equal(result.episode_seeds, expected):
            raise CheckpointError(
                f"the eval of {result.entry.label} is not of episodes {episode_set.seed}…{expected[-1]}", where, fix
            )


def _compare_sweep(
    entries: Sequence[Entry],
    baseline_entry: Entry | None,
    sweep: ScenarioSweep,
    backend: Backend,
    n_boot: int,
    progress: Progress | None,
) -> dict[str, Any]:
    per_scenario = {
        scenario: _compare_resolved(entries, baseline_entry, sweep.episode_set(scenario), backend, n_boot, progress)
        for scenario in sweep.scenarios
    }
    return {
        "formation": sweep.formation,
        "episodes": sweep.episodes,
        "seed": sweep.seed,
        "entries": [e.ref for e in entries],
        "scenarios": per_scenario,
    }
