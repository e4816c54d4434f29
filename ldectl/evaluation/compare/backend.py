"""Getting an entry's per-episode records: a stored evaluation of the run, or a fresh one.

A run's stored evaluation of exactly the episode set (and of the checkpoint
it would evaluate now) is read back from its ``evals/`` folder instead of
being re-run (:func:`find_stored_eval`); a fresh evaluation of a run is
stored under the run. Controllers are not stored anywhere: they are cheap,
deterministic functions of the code and the episode set, so a cache could
only ever serve stale numbers after an upgrade, and writing outside run
folders would break the registry's one-writer-per-folder rule.

:class:`Backend` is how entries are evaluated, stored and read back;
:class:`RunnerBackend` is the real one. The evaluation runner, the policies
and the simulator's metric names pull in torch, so they are imported where
they are used: the rest of this package loads without it.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

import numpy as np

import ldectl
from ldectl.errors import LdectlError, UsageError
from ldectl.evaluation.compare.entries import Entry
from ldectl.evaluation.compare.episode_sets import RANDOM_SCENARIO, EpisodeSet
from ldectl.specs.loading import load_formation, load_scenario
from ldectl.store.registry import Registry, Run

logger = logging.getLogger(__name__)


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

    def checkpoint_key(self, run: Run) -> dict[str, Any]: ...

    def identity(self, episode_set: EpisodeSet) -> dict[str, Any]: ...

    def evaluate(self, entry: Entry, episode_set: EpisodeSet) -> tuple[dict[str, np.ndarray], str, Any]: ...

    def store(self, entry: Entry, episode_set: EpisodeSet, result: Any) -> str: ...

    def load(self, run: Run, meta: Mapping[str, Any]) -> dict[str, np.ndarray]: ...


# ----------------------------------------------------------------------------
# reusing stored evaluations


def find_stored_eval(
    run: Run,
    episode_set: EpisodeSet,
    checkpoint: Mapping[str, Any] | None = None,
    identity: Mapping[str, Any] | None = None,
    shield: str | None = None,
) -> Mapping[str, Any] | None:
    """The newest eval of ``run`` on exactly ``episode_set`` and checkpoint, if any.

    ``checkpoint`` is ``{"checkpoint": "best"|"last", "checkpoint_file":
    "checkpoints/step_<n>.h5"}`` as :meth:`RunnerBackend.checkpoint_key` gives
    it. A stored eval must name the same pointer and, when it records one, the
    same file. Evals recorded by ``ldectl eval`` name only the pointer; one of
    those counts when the pointer's file is older than the eval: pointers only
    ever move to newly written files, so it cannot have moved since.
    ``identity`` holds spec content hashes that must agree where the stored
    entry has them. The stored eval must have flown under the same ``shield``
    (an eval recorded without one flew none).
    """
    checkpoint = checkpoint or {}
    identity = identity or {}

    def matches(meta: Mapping[str, Any]) -> bool:
        if not (episode_set.matches(meta) and meta.get("path")):
            return False
        if meta.get("shield") != shield:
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
        meta = find_stored_eval(entry.run, episode_set, backend.checkpoint_key(entry.run), backend.identity(episode_set),
                                entry.shield)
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
    """The records without their ``seed`` key, which becomes the episode seeds."""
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
# the real backend: evaluation runner + registry


class RunnerBackend:
    """The real backend: ``ldectl.evaluation.policies`` evaluates, the run's ``evals/`` folder stores.

    Per-episode records come back under the aggregate names of docs/metrics.md
    (``episode_collision`` → ``episode_collision_rate``, ``mission_success`` →
    ``mission_success_rate``); the world's ``steps`` record is not a metric and
    its ``seed`` record becomes the entry's episode seeds.
    """

    def __init__(self, registry: Registry | Path | str | None = None, device: str = "auto", checkpoint: str = "best") -> None:
        if checkpoint not in ("best", "last"):
            raise UsageError(f"checkpoint {checkpoint!r} is neither best nor last", "--checkpoint", "pass best or last")
        self.registry = registry
        self.device = device
        self.checkpoint = checkpoint
        self._identities: dict[tuple[str, str], dict[str, str]] = {}

    def controller_names(self) -> Sequence[str]:
        from ldectl.evaluation.policies import controller_names

        return tuple(controller_names())

    def shield_names(self) -> Sequence[str]:
        from ldectl.evaluation.policies import shield_names

        return tuple(shield_names())

    def checkpoint_key(self, run: Any) -> dict[str, Any]:
        """Which checkpoint an evaluation of ``run`` flies now: the pointer and the file it names."""
        path = run.resolve_checkpoint(self.checkpoint)
        return {"checkpoint": self.checkpoint, "checkpoint_file": f"checkpoints/{path.name}"}

    def identity(self, episode_set: EpisodeSet) -> dict[str, Any]:
        """Content hashes of the scenario and formation, so an edited YAML file is not mistaken for the stored one."""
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
        where: dict[str, Any] = {"random": episode_set.episodes} if episode_set.random else {"episodes": episode_set.episodes}
        if not episode_set.random or episode_set.scenario != RANDOM_SCENARIO:
            where["scenario"] = episode_set.scenario_source
        registry = None if entry.run is None else entry.run.registry.root
        result = evaluate_named(name, **where, formation=episode_set.formation_source, seed=episode_set.seed, device=self.device,
                                registry=registry, checkpoint=self.checkpoint, shield=entry.shield)
        return metric_records(result.records), str(result.policy), result

    def store(self, entry: Entry, episode_set: EpisodeSet, result: Any) -> str:
        from ldectl.evaluation.runner import write_eval_records

        eval_id, path = entry.run.new_eval_path()
        write_eval_records(path, result)
        meta = {
            **episode_set.describe(),
            **self.identity(episode_set),
            **self.checkpoint_key(entry.run),
            **({"shield": entry.shield} if entry.shield else {}),
            "policy": result.policy,
            "energy_model": result.energy_model,
            "summary": {k: v.get("mean") for k, v in result.metrics.items()},
            "source": "compare",
            "ldectl_version": ldectl.__version__,
        }
        entry.run.record_eval(eval_id, path, meta)
        return eval_id

    def load(self, run: Run, meta: Mapping[str, Any]) -> dict[str, np.ndarray]:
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
