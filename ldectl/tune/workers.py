"""Tuning workers: the loop one worker runs, and the executors that start workers.

A worker repeatedly takes work from the study until the budget is spent: a
stale trial (its worker died) that it manages to claim, else a new trial
asked from the sampler, and runs it (:func:`ldectl.tune.trial.run_trial`).
Workers share nothing but the study's journal and the registry, so any
number of them, in processes of one machine (``local``) or jobs of a SLURM
array (``slurm``), tune one study; a killed tune is restarted by running the
same command again.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from optuna.trial import TrialState

from ldectl.errors import LdectlError
from ldectl.specs.loading import load_file
from ldectl.specs.tune import TuneSpec, applicable_space
from ldectl.store.registry import Registry
from ldectl.tune.study import claim, distributions, enqueue_baseline, finished_count, is_stale, open_study, study_name, study_status
from ldectl.tune.trial import base_experiment, run_trial

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TuneRequest:
    """What `ldectl tune SPACE` asks for (picklable, so a worker process can take it)."""

    space_path: str
    algo: str | None
    trials: int | None
    registry: str | None
    device: str = "auto"


def load_space(path: Path) -> TuneSpec:
    """A tune file, validated."""
    kind, spec = load_file(path, "tune")
    assert isinstance(spec, TuneSpec)  # load_file returns the model of the kind asked for
    return spec


def resolve_request(request: TuneRequest) -> tuple[TuneSpec, str, int, Registry]:
    """The space, the learner, the total trials and the registry a request means."""
    path = Path(request.space_path)
    spec = load_space(path)
    algo = request.algo or (spec.base.algorithm.kind if not isinstance(spec.base, str) else None)
    if algo is None:
        algo = base_experiment(spec, "lde-maddpg", path.parent).algorithm.kind  # the base file's own learner
    return spec, algo, request.trials or spec.budget.trials, Registry(request.registry)


def worker_loop(request: TuneRequest, should_stop: Callable[[], bool] = lambda: False, worker: int = 0) -> int:
    """Run trials of the request's study until its budget is spent or ``should_stop()``; returns trials run here.
    ``worker`` (0, 1, ...) tells workers started together apart, so their samplers draw different trials."""
    spec, algo, total, registry = resolve_request(request)
    path = Path(request.space_path)
    space = applicable_space(spec, algo)
    base = base_experiment(spec, algo, path.parent)
    name = study_name(spec, algo)
    study = open_study(registry, name, spec, worker=worker)
    if "algorithm" not in study.user_attrs:
        study.set_user_attr("algorithm", algo)
        study.set_user_attr("space", spec.name)
        study.set_user_attr("budget", {"trials": total, "frames_per_trial": spec.budget.frames_per_trial})
        study.set_user_attr("objective", spec.objective.model_dump(mode="json"))
    if spec.sampler.baseline_first:
        enqueue_baseline(registry, study, base, space)
    ran = 0
    while not should_stop():
        stale = [t for t in study.get_trials(deepcopy=False) if is_stale(t, registry)]
        frozen = next((t for t in stale if claim(registry, name, t)), None)
        if frozen is None:
            if finished_count(study) >= total:
                break
            number = study.ask(distributions(space)).number
            frozen = next(t for t in study.get_trials(deepcopy=False) if t.number == number)
        try:
            status = run_trial(study, frozen, spec=spec, base=base, registry=registry, device=request.device,
                               should_stop=should_stop)
        except LdectlError as exc:  # a sampled combination the spec refuses, a damaged run: this trial fails, others go on
            logger.warning("trial %d failed: %s", frozen.number, exc.line())
            study.tell(frozen.number, state=TrialState.FAIL)
            status = "failed"
        ran += 1
        if status == "interrupted":
            break
    return ran


def _worker_main(request: TuneRequest, threads: int, worker: int) -> None:
    """A worker process: its share of the threads; SIGINT/SIGTERM checkpoint the trial in hand and stop."""
    import torch

    torch.set_num_threads(threads)
    received: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: received.append(signum))
    worker_loop(request, lambda: bool(received), worker)


def _wait_for(workers: list[Any], should_stop: Callable[[], bool], poll_s: float = 0.5) -> None:
    """Join the worker processes; once ``should_stop()`` (a signal to this process alone, e.g. SIGTERM from a job
    scheduler), pass SIGTERM on to every worker still running, so each checkpoints its trial and stops."""
    while alive := [w for w in workers if w.is_alive()]:
        if should_stop():
            for w in alive:
                if w.pid is not None:
                    os.kill(w.pid, signal.SIGTERM)
            for w in alive:
                w.join()
            return
        alive[0].join(timeout=poll_s)


def run_local(request: TuneRequest, jobs: int, should_stop: Callable[[], bool]) -> dict[str, Any]:
    """Tune with ``jobs`` workers on this machine (in this process when ``jobs`` is 1); returns the study status."""
    spec, algo, _, registry = resolve_request(request)
    if jobs <= 1:
        worker_loop(request, should_stop)
    else:
        threads = max(1, (os.cpu_count() or 1) // jobs)
        context = multiprocessing.get_context("spawn")
        env_before = os.environ.get("OMP_NUM_THREADS")
        os.environ["OMP_NUM_THREADS"] = str(threads)  # each worker its share of the cores
        try:
            workers = [context.Process(target=_worker_main, args=(request, threads, k)) for k in range(jobs)]
            for w in workers:
                w.start()
            _wait_for(workers, should_stop)
        finally:
            if env_before is None:
                os.environ.pop("OMP_NUM_THREADS", None)
            else:
                os.environ["OMP_NUM_THREADS"] = env_before
    return study_status(open_study(registry, study_name(spec, algo))).to_json()
