"""A tuning study on Optuna: its storage in the registry, its sampler and pruner, and its state.

The study lives in ``<registry>/tune/<study>.journal`` (Optuna's journal
storage: an append-only file with file locks, so many workers on a shared
filesystem tune one study, and a killed tune loses no finished trial). Its
name is ``<space name>-<learner>``, so one space tunes each learner in a
study of its own with the same budget. Trials that a dead worker left
``RUNNING`` are *stale*; a worker claims one with an exclusive file under
``<registry>/tune/<study>.claims/`` before it resumes it, so no trial runs twice.
The first worker of a fresh study queues the baseline trial (the learner's
defaults) and leaves ``<registry>/tune/<study>.baseline``, so it is queued once.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, TrialState

from ldectl.errors import RunNotFoundError, UsageError
from ldectl.specs.tune import Categorical, Distribution, IntRange, LogUniform, TuneSpec, Uniform
from ldectl.store.registry import Registry
from ldectl.sweep.jobs import worker_info

optuna.logging.set_verbosity(optuna.logging.WARNING)

_JSON_PREFIX = "json:"  # categorical choices Optuna cannot hold (lists) travel as JSON text


def study_name(spec: TuneSpec, algo: str) -> str:
    """``<space name>-<learner>``."""
    return f"{spec.name}-{algo}"


def study_dir(registry: Registry) -> Path:
    return registry.root / "tune"


def journal_path(registry: Registry, name: str) -> Path:
    return study_dir(registry) / f"{name}.journal"


def trial_label(name: str, number: int) -> str:
    """The registry label of trial ``number``: ``tune.<study>.t<number>``."""
    return f"tune.{name}.t{number:03d}"


SEED_STRIDE = 1_000_003  # sampler seeds of successive sessions of a study lie this far apart (ours: a prime, above any worker count)


def sampler_seed(base: int, started: int, worker: int) -> int:
    """The seed of one worker's sampler: the space's ``base`` seed for the first worker of a fresh study, and a
    different stream for every other worker (``worker``) and every later session (``started`` trials already in the
    study), so workers that start together, or a restarted tune, do not draw each other's random startup trials again."""
    return (base + SEED_STRIDE * started + worker) % 2**32


def open_study(registry: Registry, name: str, spec: TuneSpec | None = None, *, worker: int = 0) -> optuna.Study:
    """The study ``name`` of ``registry``: created from ``spec`` if it does not exist, else loaded; with ``spec``, its
    sampler is seeded for ``worker`` (:func:`sampler_seed`).

    Raises:
        RunNotFoundError: loading (no ``spec``) a study that does not exist.
    """
    path = journal_path(registry, name)
    if spec is None and not path.is_file():
        known = ", ".join(sorted(p.stem for p in study_dir(registry).glob("*.journal"))) or "none"
        raise RunNotFoundError(f"study '{name}' not found", f"{study_dir(registry)} (studies: {known})",
                               "start it with `ldectl tune SPACE.yaml`")
    registry.open()
    path.parent.mkdir(parents=True, exist_ok=True)
    storage = JournalStorage(JournalFileBackend(str(path)))
    if spec is None:
        return optuna.load_study(study_name=name, storage=storage)
    try:
        started = len(storage.get_all_trials(storage.get_study_id_from_name(name), deepcopy=False))
    except KeyError:  # a new study
        started = 0
    seed = sampler_seed(spec.sampler.seed, started, worker)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=spec.sampler.startup_trials)
    return optuna.create_study(storage=storage, study_name=name, direction="maximize", load_if_exists=True,
                               sampler=sampler, pruner=_pruner(spec))


def _pruner(spec: TuneSpec) -> optuna.pruners.BasePruner:
    p = spec.pruning
    if p.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=p.startup_trials, n_warmup_steps=p.warmup_frames)
    if p.pruner == "successive_halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=max(1, p.warmup_frames))
    return optuna.pruners.NopPruner()


def distributions(space: dict[str, Distribution]) -> dict[str, BaseDistribution]:
    """Optuna's distribution for each dotted field."""
    out: dict[str, BaseDistribution] = {}
    for path, dist in space.items():
        if isinstance(dist, LogUniform):
            out[path] = FloatDistribution(dist.low, dist.high, log=True)
        elif isinstance(dist, Uniform):
            out[path] = FloatDistribution(dist.low, dist.high)
        elif isinstance(dist, IntRange):
            out[path] = IntDistribution(dist.low, dist.high, log=dist.log, step=dist.step)
        elif isinstance(dist, Categorical):
            out[path] = CategoricalDistribution([_encode_choice(c) for c in dist.choices])
    return out


def _encode_choice(value: Any) -> Any:
    return value if value is None or isinstance(value, bool | int | float | str) else _JSON_PREFIX + json.dumps(value)


def decode_params(params: dict[str, Any]) -> dict[str, Any]:
    """A trial's parameters as experiment values (JSON-encoded choices decoded)."""
    return {k: json.loads(v[len(_JSON_PREFIX):]) if isinstance(v, str) and v.startswith(_JSON_PREFIX) else v
            for k, v in params.items()}


# ---------------------------------------------------------------------------
# workers and stale trials


def worker_identity() -> dict[str, Any]:
    """Host, pid and, under SLURM, the job of this worker (:func:`ldectl.sweep.jobs.worker_info`)."""
    return worker_info()


def _alive(identity: dict[str, Any]) -> bool | None:
    """True/False for a worker on this host; None when it ran elsewhere (cannot tell)."""
    if identity.get("host") != socket.gethostname():
        return None
    try:
        os.kill(int(identity.get("pid", -1)), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, OverflowError):
        return True
    return True


def is_stale(trial: FrozenTrial, registry: Registry) -> bool:
    """A RUNNING trial whose worker is gone: dead on this host, or its run no longer ``running``."""
    if trial.state != TrialState.RUNNING:
        return False
    alive = _alive(trial.user_attrs.get("worker", {}))
    if alive is False:
        return True
    run_id = trial.user_attrs.get("run_id")
    if alive is None and run_id:
        try:
            status = registry.get(run_id).status()  # "interrupted" once its writer lock is free
        except (RunNotFoundError, UsageError):
            return False
        return status in ("interrupted", "failed")
    return False


def _inside(dist: BaseDistribution, value: Any) -> bool:
    if isinstance(dist, CategoricalDistribution):
        return _encode_choice(value) in dist.choices
    if isinstance(dist, FloatDistribution | IntDistribution):
        return isinstance(value, int | float) and not isinstance(value, bool) and dist.low <= value <= dist.high
    return False


def baseline_params(base: Any, space: dict[str, Distribution]) -> dict[str, Any]:
    """The base experiment's own values of the space's fields that lie inside their distributions (Optuna's form)."""
    data = base.model_dump(mode="json")
    out: dict[str, Any] = {}
    for path, dist in distributions(space).items():
        value: Any = data
        for part in path.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if _inside(dist, value):
            out[path] = _encode_choice(value)
    return out


def enqueue_baseline(registry: Registry, study: optuna.Study, base: Any, space: dict[str, Distribution]) -> bool:
    """Queue the baseline trial (:func:`baseline_params`) once per study, whichever worker gets here first; True when
    this call queued it."""
    path = study_dir(registry) / f"{study.study_name}.baseline"
    if path.exists() or study.get_trials(deepcopy=False):  # queued already, or a study begun without one
        return False
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    params = baseline_params(base, space)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(params))
    study.enqueue_trial(params, user_attrs={"baseline": True})
    return True


def claim(registry: Registry, name: str, trial: FrozenTrial) -> bool:
    """Claim stale ``trial`` for this worker; False when another worker claimed it first."""
    folder = study_dir(registry) / f"{name}.claims"
    folder.mkdir(parents=True, exist_ok=True)
    generation = len(list(folder.glob(f"t{trial.number:05d}-*")))
    path = folder / f"t{trial.number:05d}-{generation:03d}"
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(worker_identity()))
    return True


# ---------------------------------------------------------------------------
# status


@dataclass
class StudyStatus:
    """What `ldectl tune status` shows."""

    name: str
    states: dict[str, int]
    best: dict[str, Any] | None
    trials: list[dict[str, Any]]

    def to_json(self) -> dict[str, Any]:
        return {"study": self.name, "states": self.states, "best": self.best, "trials": self.trials}


def study_status(study: optuna.Study) -> StudyStatus:
    trials = study.get_trials(deepcopy=False)
    states: dict[str, int] = {}
    rows = []
    for t in trials:
        states[t.state.name.lower()] = states.get(t.state.name.lower(), 0) + 1
        rows.append({"number": t.number, "state": t.state.name.lower(), "value": t.value,
                     "params": decode_params(t.params), "run_id": t.user_attrs.get("run_id"),
                     "label": trial_label(study.study_name, t.number), "worker": t.user_attrs.get("worker"),
                     "baseline": bool(t.user_attrs.get("baseline"))})
    best = None
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    if complete:
        b = study.best_trial
        best = {"number": b.number, "value": b.value, "params": decode_params(b.params), "run_id": b.user_attrs.get("run_id"),
                "scores": b.user_attrs.get("scores"), "baseline": bool(b.user_attrs.get("baseline"))}
    return StudyStatus(study.study_name, states, best, rows)


def finished_count(study: optuna.Study) -> int:
    """Trials that count against the budget: complete, pruned, failed, and live running ones."""
    counted = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING)
    return len(study.get_trials(deepcopy=False, states=counted))
