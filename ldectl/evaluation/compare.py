"""Comparing policies on one seeded episode set: the library behind ``ldectl compare``.

This module owns how several entries (trained runs or classical controllers)
are put side by side:

- every entry is evaluated on the *same* episode set (scenario, formation,
  episode count, first episode seed), so episode ``k`` is the same episode for
  every entry and paired statistics are valid;
- a run's stored evaluation of exactly that set (and of the checkpoint it
  would evaluate now) is read back from its ``evals/`` folder instead of being
  re-run; a fresh evaluation of a run is stored under the run. Controllers are
  not stored anywhere: they are cheap, deterministic functions of the code and
  the episode set, so a cache could only ever serve stale numbers after an
  upgrade, and writing outside run folders would break the registry's
  one-writer-per-folder rule;
- runs that differ only in their training seed form a *seed group*,
  summarised by the interquartile mean over seeds with a bootstrap CI over
  seeds (``stats.seed_group_summary``);
- with a baseline, each other entry gets per-metric paired differences
  (entry − baseline) over the common episodes, a paired bootstrap CI and the
  probability of improvement in the metric's direction.

Every function returns plain JSON-ready dicts (the ``compare --json`` shape,
``schema_version`` added by the CLI); rendering lives in ``ldectl.report``::

    {"scenario", "formation", "episodes", "seed", "random",
     "entries": [{"entry", "label", "policy", "run_id", "algo", "seed", "eval_id", "reused",
                  "metrics": {key: {"mean", "std", "ci95": [lo, hi], "n"}}}],
     "groups":  [{"label", "algo", "members": [entry...], "run_ids", "seeds",
                  "metrics": {key: {"iqm", "mean", "ci95", "n_seeds"}},
                  "per_seed": {key: [value per member]}}],
     "baseline": entry,                                    # with a baseline only
     "paired":  {entry: {key: {"mean_diff", "ci95", "prob_improvement", "n",
                               "higher_is_better"}}}}      # with a baseline only

``--scenario all-paper`` gives ``{"formation", "episodes", "seed", "entries":
[entry...], "scenarios": {"s1": <the object above>, ..., "s8": ...}}``.
Metric keys are SPEC §9's aggregate names plus ``episode_reward``; a metric
undefined in an episode (flight time of a failed one) is left out of its
``n``, and ``mean``/``std``/``ci95`` are ``null`` when it is never defined.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml

from ldectl.errors import CheckpointError, LdectlError, UsageError
from ldectl.evaluation.stats import HIGHER_IS_BETTER, N_BOOT, paired_difference, seed_group_summary, summarize

logger = logging.getLogger(__name__)

PAPER_SCENARIOS: tuple[str, ...] = tuple(f"s{i}" for i in range(1, 9))
"""The eight scenarios of the paper's collision-rate comparison (``--scenario all-paper``)."""

ALL_PAPER = "all-paper"

# Spec fields that do not make two runs different experiments: the seed is
# what a seed group varies, the label and device only say where and as what
# the run was trained.
_SEED_GROUP_IGNORED_FIELDS = ("seed", "name", "device")

Progress = Callable[[str], None]


# ----------------------------------------------------------------------------
# what is compared


@dataclass(frozen=True)
class EpisodeSet:
    """The episodes every entry is evaluated on: episode ``i`` uses seed ``seed + i``.

    ``scenario`` and ``formation`` are labels (a shipped name or a file's
    stem), as results and stored evals name them; ``scenario_ref`` and
    ``formation_ref`` are what to load when that differs (a YAML path).
    """

    scenario: str
    formation: str
    episodes: int
    seed: int
    random: bool = False
    scenario_ref: str | None = None
    formation_ref: str | None = None

    @classmethod
    def named(cls, scenario: str, formation: str, episodes: int, seed: int, random: bool = False) -> EpisodeSet:
        """An episode set from command-line references (names or YAML paths)."""
        from ldectl.specs.loading import spec_label

        return cls(spec_label(scenario), spec_label(formation), episodes, seed, random, scenario_ref=scenario,
                   formation_ref=formation)

    @property
    def scenario_source(self) -> str:
        return self.scenario_ref or self.scenario

    @property
    def formation_source(self) -> str:
        return self.formation_ref or self.formation

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise UsageError(
                f"episode count {self.episodes!r} must be a positive integer", "--episodes", "pass --episodes 1 or more"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise UsageError(f"seed {self.seed!r} must be a non-negative integer", "--seed", "pass --seed 0 or more")

    def describe(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "formation": self.formation,
            "episodes": self.episodes,
            "seed": self.seed,
            "random": self.random,
        }

    def matches(self, meta: Mapping[str, Any]) -> bool:
        """True if a stored eval's metadata describes exactly this episode set."""
        return (
            meta.get("scenario") == self.scenario
            and meta.get("formation") == self.formation
            and meta.get("episodes") == self.episodes
            and meta.get("seed") == self.seed
            and bool(meta.get("random", False)) == self.random
        )


@dataclass
class Entry:
    """One thing being compared: a controller or a registry run."""

    ref: str
    """What the user typed (run id, label or controller name)."""
    policy: str
    """The controller name, or the run's algorithm."""
    run: Any = None
    """The :class:`ldectl.store.registry.Run`, for a trained run."""

    @property
    def run_id(self) -> str | None:
        return None if self.run is None else self.run.id

    @property
    def algo(self) -> str:
        return self.policy

    @property
    def key(self) -> str:
        """Identity for de-duplication: the run id or the controller name."""
        return self.run_id or f"controller:{self.policy}"

    @property
    def label(self) -> str:
        """Short display name: controller name, run label, or algorithm/seed/id suffix."""
        if self.run is None:
            return self.policy
        manifest = self.run.manifest
        if manifest.get("name"):
            return str(manifest["name"])
        return f"{self.policy}/seed{manifest.get('seed')}/{self.run.id[-6:]}"


@dataclass
class EntryResult:
    """An entry's per-episode records on the episode set and where they came from."""

    entry: Entry
    records: dict[str, np.ndarray]
    """Metric key -> values per episode, shape ``(episodes,)``."""
    policy_name: str
    eval_id: str | None = None
    reused: bool = False
    episode_seeds: np.ndarray | None = None
    """Seed of each episode, shape ``(episodes,)``, when the records carry it."""


class Backend(Protocol):
    """How entries are resolved, evaluated, stored and read back.

    :class:`RunnerBackend` is the real one (the evaluation runner and the
    registry); tests may pass another.
    """

    def controller_names(self) -> Sequence[str]: ...

    def checkpoint_key(self, run: Any) -> dict[str, Any]: ...

    def identity(self, episode_set: EpisodeSet) -> dict[str, Any]: ...

    def evaluate(self, entry: Entry, episode_set: EpisodeSet) -> tuple[dict[str, np.ndarray], str, Any]: ...

    def store(self, entry: Entry, episode_set: EpisodeSet, result: Any) -> str: ...

    def load(self, run: Any, meta: Mapping[str, Any]) -> dict[str, np.ndarray]: ...


# ----------------------------------------------------------------------------
# resolving and evaluating entries


def resolve_entries(refs: Sequence[str], registry: Any, backend: Backend) -> list[Entry]:
    """Turn command-line references into entries, dropping repeats (same run or controller).

    Controller names win over run labels of the same spelling; a run id always
    names the run. The registry (default: :func:`default_registry_root`) is
    only opened when a reference is not a controller, so comparing
    controllers needs no registry.
    """
    from ldectl.store.registry import RUN_ID_RE

    if not refs:
        raise UsageError("nothing to compare", "ENTRY...", "pass run ids, labels or controller names (straight, apf)")
    controllers = set(backend.controller_names())
    entries: list[Entry] = []
    seen: set[str] = set()
    for ref in refs:
        if ref in controllers and not RUN_ID_RE.match(ref):
            entry = Entry(ref=ref, policy=ref)
        else:
            if registry is None:
                from ldectl.store.registry import Registry

                registry = Registry()
            run = registry.get(ref)
            entry = Entry(ref=ref, policy=str(run.manifest.get("algo") or "run"), run=run)
        if entry.key not in seen:
            seen.add(entry.key)
            entries.append(entry)
    return entries


def find_stored_eval(
    run: Any,
    episode_set: EpisodeSet,
    checkpoint: Mapping[str, Any] | None = None,
    identity: Mapping[str, Any] | None = None,
) -> Mapping[str, Any] | None:
    """The newest eval of ``run`` on exactly ``episode_set`` and checkpoint, if any.

    ``checkpoint`` is ``{"checkpoint": "best"|"last", "checkpoint_file":
    "checkpoints/step_<n>.h5"}`` as :meth:`RunnerBackend.checkpoint_key` gives
    it. A stored eval must name the same pointer and, when it records one, the
    same file. Evals recorded by ``ldectl eval`` name only the pointer; one of
    those counts when the pointer's file is older than the eval: pointers only
    ever move to newly written files, so it cannot have moved since.
    ``identity`` holds spec content hashes that must agree where the stored
    entry has them.
    """
    checkpoint = checkpoint or {}
    identity = identity or {}

    def matches(meta: Mapping[str, Any]) -> bool:
        if not (episode_set.matches(meta) and meta.get("path")):
            return False
        if any(meta.get(k) not in (None, v) for k, v in identity.items()):
            return False
        if meta.get("checkpoint") != checkpoint.get("checkpoint"):
            return False
        if "checkpoint_file" in meta or checkpoint.get("checkpoint_file") is None:
            return meta.get("checkpoint_file") == checkpoint.get("checkpoint_file")
        return _file_older_than(run.dir / str(checkpoint["checkpoint_file"]), meta.get("created_at"))

    candidates = [meta for meta in run.refresh().get("evals") or [] if matches(meta)]
    return candidates[-1] if candidates else None


def _file_older_than(path: Path, stamp: Any) -> bool:
    """True if ``path`` was last written before the ISO-8601 time ``stamp``."""
    if not isinstance(stamp, str):
        return False
    try:
        moment = datetime.fromisoformat(stamp.replace("Z", "+00:00"))
        written = datetime.fromtimestamp(path.stat().st_mtime, tz=timezone.utc)
    except (OSError, ValueError):
        return False
    return written <= moment


def evaluate_entry(entry: Entry, episode_set: EpisodeSet, backend: Backend) -> EntryResult:
    """Per-episode records of one entry: a stored eval when one matches, else a fresh (stored) one."""
    if entry.run is not None:
        meta = find_stored_eval(entry.run, episode_set, backend.checkpoint_key(entry.run), backend.identity(episode_set))
        if meta is not None:
            try:
                records = backend.load(entry.run, meta)
            except (LdectlError, OSError, KeyError, ValueError) as exc:
                logger.warning("cannot reuse eval %s of run %s (%s); evaluating again", meta.get("eval_id"), entry.run.id, exc)
            else:
                return _result(entry, records, str(meta.get("policy") or entry.label), str(meta.get("eval_id")), True)
    records, policy_name, result = backend.evaluate(entry, episode_set)
    eval_id = backend.store(entry, episode_set, result) if entry.run is not None else None
    return _result(entry, records, policy_name, eval_id, False)


def _result(entry: Entry, records: dict[str, np.ndarray], policy: str, eval_id: str | None, reused: bool) -> EntryResult:
    records = dict(records)
    seeds = records.pop("seed", None)
    return EntryResult(
        entry,
        records,
        policy,
        eval_id=eval_id,
        reused=reused,
        episode_seeds=None if seeds is None else np.asarray(seeds, dtype=np.int64).ravel(),
    )


# ----------------------------------------------------------------------------
# seed groups


def seed_group_key(run: Any) -> str | None:
    """What two runs must share to be seeds of one experiment, or None if unknown.

    The algorithm, scenario and formation from the manifest plus the stored
    ``spec.yaml`` with the seed, label and device removed, as canonical JSON.
    """
    manifest = run.manifest
    try:
        spec = yaml.safe_load(run.spec_text())
    except (OSError, yaml.YAMLError) as exc:
        logger.warning("run %s: cannot read its spec.yaml (%s); not grouping it by seed", run.id, exc)
        return None
    if isinstance(spec, dict):
        spec = {k: v for k, v in spec.items() if k not in _SEED_GROUP_IGNORED_FIELDS}
    identity = {
        "algo": manifest.get("algo"),
        "scenario": manifest.get("scenario"),
        "formation": manifest.get("formation"),
        "spec": spec,
    }
    return json.dumps(identity, sort_keys=True, default=str)


def group_by_seed(runs: Sequence[Any]) -> list[list[Any]]:
    """Runs (in the given order) that differ only by seed, as groups of two or more.

    Runs with the same seed and key are kept in one group (they are repeats,
    e.g. a resumed copy); groups keep the order of their first member.
    """
    buckets: dict[str, list[Any]] = {}
    for run in runs:
        key = seed_group_key(run)
        if key is not None:
            buckets.setdefault(key, []).append(run)
    return [members for members in buckets.values() if len(members) >= 2]


# ----------------------------------------------------------------------------
# summaries


def validate_metrics(metrics: Sequence[str] | None) -> list[str] | None:
    """``metrics`` if each is a SPEC §9 key (or ``episode_reward``), else UsageError naming the valid ones."""
    if not metrics:
        return None
    unknown = [m for m in metrics if m not in HIGHER_IS_BETTER]
    if unknown:
        raise UsageError(f"unknown metric {', '.join(unknown)}", "--metric", f"use one of: {', '.join(HIGHER_IS_BETTER)}")
    return list(metrics)


def metric_order(keys: Sequence[str] | set[str]) -> list[str]:
    """SPEC §9 order (the ``HIGHER_IS_BETTER`` table) first, then any other keys sorted."""
    known = [k for k in HIGHER_IS_BETTER if k in keys]
    return known + sorted(k for k in keys if k not in HIGHER_IS_BETTER)


def _summaries(records: Mapping[str, np.ndarray], n_boot: int) -> dict[str, Any]:
    return {
        metric: summarize(np.asarray(records[metric], dtype=float).ravel(), n_boot=n_boot)
        for metric in metric_order(set(records))
    }


def paired_metrics(
    entry: Mapping[str, np.ndarray], baseline: Mapping[str, np.ndarray], n_boot: int = N_BOOT
) -> dict[str, Any]:
    """Per-metric paired difference (entry − baseline) over the same episodes.

    ``entry`` and ``baseline`` map metric keys to per-episode arrays ``(episodes,)``
    in the same episode order. Each value is ``stats.paired_difference``'s dict
    plus ``higher_is_better``, the direction ``prob_improvement`` was scored in.
    """
    out: dict[str, Any] = {}
    for metric in metric_order(set(entry) & set(baseline)):
        higher = HIGHER_IS_BETTER.get(metric, True)
        diff = paired_difference(
            np.asarray(entry[metric], dtype=float).ravel(),
            np.asarray(baseline[metric], dtype=float).ravel(),
            higher_is_better=higher,
            n_boot=n_boot,
        )
        out[metric] = {**diff, "higher_is_better": higher}
    return out


def _group_payload(label: str, members: Sequence[EntryResult], n_boot: int) -> dict[str, Any]:
    metrics: dict[str, Any] = {}
    per_seed: dict[str, list[float | None]] = {}
    keys = set.intersection(*(set(m.records) for m in members))
    for metric in metric_order(keys):
        values = []
        for member in members:
            finite = np.asarray(member.records[metric], dtype=float).ravel()
            finite = finite[np.isfinite(finite)]
            values.append(float(finite.mean()) if finite.size else float("nan"))
        per_seed[metric] = [v if np.isfinite(v) else None for v in values]
        metrics[metric] = seed_group_summary(np.asarray(values), n_boot=n_boot)
    first = members[0].entry
    return {
        "label": label,
        "algo": first.algo,
        "members": [m.entry.ref for m in members],
        "run_ids": [m.entry.run_id for m in members],
        "seeds": [m.entry.run.manifest.get("seed") for m in members],
        "metrics": metrics,
        "per_seed": per_seed,
    }


def _entry_payload(result: EntryResult, n_boot: int) -> dict[str, Any]:
    entry = result.entry
    return {
        "entry": entry.ref,
        "label": entry.label,
        "policy": result.policy_name,
        "run_id": entry.run_id,
        "algo": entry.algo,
        "seed": None if entry.run is None else entry.run.manifest.get("seed"),
        "eval_id": result.eval_id,
        "reused": result.reused,
        "metrics": _summaries(result.records, n_boot),
    }


def _unique_labels(labels: Sequence[str]) -> list[str]:
    counts: dict[str, int] = {}
    out = []
    for label in labels:
        counts[label] = counts.get(label, 0) + 1
        out.append(label if counts[label] == 1 else f"{label} #{counts[label]}")
    return out


# ----------------------------------------------------------------------------
# the comparison


def compare(
    refs: Sequence[str],
    episode_set: EpisodeSet,
    *,
    registry: Any = None,
    baseline: str | None = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Evaluate ``refs`` (and ``baseline``) on ``episode_set``; the ``compare --json`` payload.

    Returns the payload in the module docstring. The baseline is evaluated
    like any entry and listed among the entries (appended if not given there).
    """
    backend = backend or RunnerBackend(registry)
    entries, baseline_entry = _resolve(refs, baseline, registry, backend)
    return _compare_resolved(entries, baseline_entry, episode_set, backend, n_boot, progress)


def _resolve(refs: Sequence[str], baseline: str | None, registry: Any, backend: Backend) -> tuple[list[Entry], Entry | None]:
    """The entries (the baseline appended unless listed) and the baseline's entry."""
    entries = resolve_entries([*refs, *([baseline] if baseline else [])], registry, backend)
    if baseline is None:
        return entries, None
    key = resolve_entries([baseline], registry, backend)[0].key
    return entries, next(e for e in entries if e.key == key)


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

    payload: dict[str, Any] = {**episode_set.describe(), "entries": [_entry_payload(r, n_boot) for r in results]}

    by_run = {r.entry.run_id: r for r in results if r.entry.run is not None}
    groups = group_by_seed([r.entry.run for r in results if r.entry.run is not None])
    group_labels = _unique_labels([f"{by_run[g[0].id].entry.algo} ({len(g)} seeds)" for g in groups])
    payload["groups"] = [
        _group_payload(label, [by_run[run.id] for run in group], n_boot)
        for label, group in zip(group_labels, groups, strict=True)
    ]

    if baseline_entry is not None:
        base = next(r for r in results if r.entry.key == baseline_entry.key)
        payload["baseline"] = base.entry.ref
        payload["paired"] = {r.entry.ref: paired_metrics(r.records, base.records, n_boot) for r in results if r is not base}
    return payload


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


def compare_scenarios(
    refs: Sequence[str],
    scenarios: Sequence[str],
    formation: str,
    episodes: int,
    seed: int,
    *,
    registry: Any = None,
    baseline: str | None = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """One comparison per scenario (``--scenario all-paper``): ``{"scenarios": {name: payload}, ...}``."""
    backend = backend or RunnerBackend(registry)
    entries, baseline_entry = _resolve(refs, baseline, registry, backend)
    return _compare_scenarios_resolved(entries, baseline_entry, scenarios, formation, episodes, seed, backend, n_boot, progress)


def _compare_scenarios_resolved(
    entries: Sequence[Entry],
    baseline_entry: Entry | None,
    scenarios: Sequence[str],
    formation: str,
    episodes: int,
    seed: int,
    backend: Backend,
    n_boot: int,
    progress: Progress | None,
) -> dict[str, Any]:
    per_scenario = {}
    for scenario in scenarios:
        episode_set = EpisodeSet.named(scenario, formation, episodes, seed)
        per_scenario[scenario] = _compare_resolved(entries, baseline_entry, episode_set, backend, n_boot, progress)
    return {
        "formation": formation,
        "episodes": episodes,
        "seed": seed,
        "entries": [e.ref for e in entries],
        "scenarios": per_scenario,
    }


# ----------------------------------------------------------------------------
# the command-line request


@dataclass
class CompareRequest:
    """What ``ldectl compare`` was asked, before defaults are filled in from the runs."""

    refs: Sequence[str]
    scenario: str | None = None
    random: int | None = None
    formation: str | None = None
    episodes: int | None = None
    seed: int = 0
    baseline: str | None = None


def _common(entries: Sequence[Entry], key: str, flag: str, fallback: str) -> str:
    values = {str(e.run.manifest.get(key)) for e in entries if e.run is not None and e.run.manifest.get(key)}
    if len(values) > 1:
        raise UsageError(
            f"the runs were trained on different {key}s ({', '.join(sorted(values))})",
            flag,
            f"pass {flag} to choose the one to compare on",
        )
    if not values:
        return fallback
    value = values.pop()
    from ldectl.specs.loading import shipped_names

    if value not in shipped_names(f"{key}s"):
        raise UsageError(
            f"the runs were trained on {key} {value!r} from a file, not a shipped one",
            flag,
            f"pass {flag} PATH to that YAML file",
        )
    return value


def run_compare(
    request: CompareRequest,
    *,
    registry: Any = None,
    backend: Backend | None = None,
    n_boot: int = N_BOOT,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fill in defaults (scenario and formation shared by the runs, else the experiment
    defaults; 100 episodes) and run :func:`compare` or, for ``all-paper``,
    :func:`compare_scenarios`."""
    from ldectl.evaluation.policies import DEFAULT_EPISODES, DEFAULT_FORMATION, DEFAULT_SCENARIO

    backend = backend or RunnerBackend(registry)
    if request.random is not None and request.scenario is not None:
        raise UsageError("--random and --scenario both given", "--random", "pass one of them")
    entries, baseline_entry = _resolve(request.refs, request.baseline, registry, backend)
    formation = request.formation or _common(entries, "formation", "--formation", DEFAULT_FORMATION)
    if request.random is not None:
        if request.episodes is not None and request.episodes != request.random:
            raise UsageError(
                f"--random {request.random} evaluates one episode per random scenario, but --episodes is {request.episodes}",
                "--episodes",
                "leave --episodes out with --random",
            )
        episode_set = EpisodeSet.named("random", formation, request.random, request.seed, random=True)
        return _compare_resolved(entries, baseline_entry, episode_set, backend, n_boot, progress)
    episodes = request.episodes or DEFAULT_EPISODES
    scenario = request.scenario or _common(entries, "scenario", "--scenario", DEFAULT_SCENARIO)
    if scenario == ALL_PAPER:
        return _compare_scenarios_resolved(
            entries, baseline_entry, PAPER_SCENARIOS, formation, episodes, request.seed, backend, n_boot, progress
        )
    episode_set = EpisodeSet.named(scenario, formation, episodes, request.seed)
    return _compare_resolved(entries, baseline_entry, episode_set, backend, n_boot, progress)


# ----------------------------------------------------------------------------
# the real backend: evaluation runner + registry


class RunnerBackend:
    """The real backend: ``ldectl.evaluation.policies`` evaluates, the run's ``evals/`` folder stores.

    Per-episode records come back under SPEC §9's aggregate names
    (``episode_collision`` → ``episode_collision_rate``, ``mission_success`` →
    ``mission_success_rate``); the world's ``steps`` record is not a metric and
    its ``seed`` record becomes the entry's episode seeds.
    """

    def __init__(self, registry: Any = None, device: str = "auto", checkpoint: str = "best") -> None:
        if checkpoint not in ("best", "last"):
            raise UsageError(f"checkpoint {checkpoint!r} is neither best nor last", "--checkpoint", "pass best or last")
        self.registry = registry
        self.device = device
        self.checkpoint = checkpoint
        self._identities: dict[tuple[str, str], dict[str, str]] = {}

    def controller_names(self) -> Sequence[str]:
        from ldectl.evaluation.policies import controller_names

        return tuple(controller_names())

    def checkpoint_key(self, run: Any) -> dict[str, Any]:
        """Which checkpoint an evaluation of ``run`` flies now: the pointer and the file it names."""
        path = run.resolve_checkpoint(self.checkpoint)
        return {"checkpoint": self.checkpoint, "checkpoint_file": f"checkpoints/{path.name}"}

    def identity(self, episode_set: EpisodeSet) -> dict[str, Any]:
        """Content hashes of the scenario and formation, so an edited YAML file is not mistaken for the stored one."""
        from ldectl.specs.loading import load_formation, load_scenario

        key = (episode_set.scenario_source, episode_set.formation_source)
        if key not in self._identities:
            self._identities[key] = {
                "scenario_sha256": _spec_digest(load_scenario(key[0])),
                "formation_sha256": _spec_digest(load_formation(key[1])),
            }
        return self._identities[key]

    def evaluate(self, entry: Entry, episode_set: EpisodeSet) -> tuple[dict[str, np.ndarray], str, Any]:
        from ldectl.evaluation.policies import evaluate_named

        name = entry.run.id if entry.run is not None else entry.policy
        where: dict[str, Any] = {"random": episode_set.episodes} if episode_set.random else {
            "scenario": episode_set.scenario_source, "episodes": episode_set.episodes}
        registry = None if entry.run is None else entry.run.registry.root
        result = evaluate_named(name, **where, formation=episode_set.formation_source, seed=episode_set.seed, device=self.device,
                                registry=registry, checkpoint=self.checkpoint)
        return metric_records(result.records), str(result.policy), result

    def store(self, entry: Entry, episode_set: EpisodeSet, result: Any) -> str:
        import ldectl
        from ldectl.evaluation.runner import write_eval_records

        eval_id, path = entry.run.new_eval_path()
        write_eval_records(path, result)
        meta = {
            **episode_set.describe(),
            **self.identity(episode_set),
            **self.checkpoint_key(entry.run),
            "policy": result.policy,
            "energy_model": result.energy_model,
            "summary": {k: v.get("mean") for k, v in result.metrics.items()},
            "source": "compare",
            "ldectl_version": ldectl.__version__,
        }
        entry.run.record_eval(eval_id, path, meta)
        return eval_id

    def load(self, run: Any, meta: Mapping[str, Any]) -> dict[str, np.ndarray]:
        from ldectl.evaluation.runner import read_eval_records

        _, records = read_eval_records(run.dir / str(meta["path"]))
        return metric_records(records)


def metric_records(records: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """World per-episode records under their aggregate metric names; ``steps`` dropped, ``seed`` kept."""
    from ldectl.sim.metrics import AGGREGATE_NAMES

    out = {}
    for key, values in records.items():
        if key == "steps":
            continue
        out[AGGREGATE_NAMES.get(key, key)] = np.asarray(values)
    return out


def _spec_digest(spec: Any) -> str:
    text = json.dumps(spec.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
