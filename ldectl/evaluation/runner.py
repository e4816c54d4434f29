"""The evaluation runner: roll a policy out over a fixed set of episodes and summarise them.

All episodes run as one batch (B = episodes) and env i plays the episode of seed
``seed + i``, so the same flags give every policy the same episodes, in the
same order; ``compare`` pairs them episode by episode. There is no autoreset:
each env is stepped until its episode ends, its per-episode record is taken
(``World.finished_metrics``) on the step it ends, and the rollout stops when
every env has ended. A finished env keeps receiving zero commands (the world
freezes its accumulators) until the batch is done.

A policy is any callable ``Observation -> actions (B, N, action_dims)`` in m/s
(a classical controller or a trained actor). One that needs more than the
observation (a safety filter reading exact positions) may define
``attach(world)``, called once before the rollout.
"""

from __future__ import annotations

import math
import os
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from pydantic import BaseModel

from ldectl.errors import SpecError
from ldectl.evaluation.stats import summarize
from ldectl.evaluation.trajectories import TrajectoryRecorder
from ldectl.sim import World
from ldectl.sim.device import resolve_device
from ldectl.sim.metrics import AGGREGATE_NAMES
from ldectl.sim.types import Observation
from ldectl.specs.checks import check_batch
from ldectl.specs.defaults import DEFAULT_EVAL_EPISODES
from ldectl.specs.limits import SEED_MAX
from ldectl.specs.loading import spec_label
from ldectl.specs.resolve import resolve_pair
from ldectl.store.disk import writing
from ldectl.store.durable import fsync_dir, fsync_file
from ldectl.store.hdf5_checks import check_declared_size

EVAL_FORMAT = "ldectl.eval"
EVAL_FORMAT_VERSION = 1


class Policy(Protocol):
    """What ``evaluate`` flies: observation in, velocity commands in m/s out."""

    def __call__(self, obs: Observation) -> torch.Tensor: ...


ProgressCallback = Callable[[int, int], None]
"""Called after each step with (envs finished, envs in total)."""


@dataclass
class EvalResult:
    """Per-episode records of one evaluation and their summaries.

    ``records`` maps each per-episode key of the world (``collision_rate``,
    ``episode_collision``, …, ``steps``, ``seed``) to an array ``(episodes,)``;
    ``metrics`` maps each aggregate key of docs/metrics.md (``episode_collision_rate``,
    ``mission_success_rate``, …) to ``{"mean", "std", "ci95", "n"}``.
    """

    policy: str
    scenario: str
    formation: str
    episodes: int
    seed: int
    energy_model: str
    records: dict[str, np.ndarray]
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    encounters: dict[str, Any] = field(default_factory=dict)
    run_id: str | None = None
    device: str = "cpu"

    def to_json(self) -> dict[str, Any]:
        """The ``eval`` JSON object of docs/cli.md (without ``schema_version``, which ``emit_json`` adds)."""
        return {
            "run_id": self.run_id,
            "policy": self.policy,
            "scenario": self.scenario,
            "formation": self.formation,
            "episodes": self.episodes,
            "seed": self.seed,
            "energy_model": self.energy_model,
            "metrics": self.metrics,
            "encounters": self.encounters,
        }


def summarize_records(records: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Aggregate every per-episode metric under its docs/metrics.md name (``steps`` and ``seed`` are not metrics)."""
    out: dict[str, dict[str, Any]] = {}
    for key, values in records.items():
        if key in ("steps", "seed"):
            continue
        out[AGGREGATE_NAMES.get(key, key)] = summarize(np.asarray(values, dtype=float))
    return out


def encounter_summary(records: dict[str, np.ndarray]) -> dict[str, Any]:
    """How often obstacles were met without an answer, over all episodes."""
    unanswered = np.asarray(records.get("unanswered_encounters", []), dtype=float)
    response = np.asarray(records.get("response_time_s", []), dtype=float)
    return {
        "unanswered_total": int(np.nansum(unanswered)) if unanswered.size else 0,
        "episodes_with_unanswered": int(np.count_nonzero(unanswered > 0)),
        "episodes_with_response": int(np.count_nonzero(np.isfinite(response))),
    }


def evaluate(
    policy: Policy,
    scenario: str | BaseModel,
    formation: str | BaseModel,
    episodes: int = DEFAULT_EVAL_EPISODES,
    seed: int = 0,
    *,
    device: str | torch.device = "cpu",
    save_trajectories: Path | None = None,
    policy_name: str | None = None,
    run_id: str | None = None,
    progress: ProgressCallback | None = None,
) -> EvalResult:
    """Fly ``policy`` over episodes ``seed … seed + episodes − 1`` of one scenario and formation.

    Args:
        policy: callable ``Observation -> (B, N, action_dims)`` m/s; may define ``attach(world)``.
        scenario, formation: shipped names, YAML paths or spec models (``"random"``
            for the seeded random scenarios).
        episodes: number of episodes B, all run as one batch.
        seed: seed of the first episode; env i plays ``seed + i``.
        device: torch device of the world (``"auto"`` picks CUDA when present).
        save_trajectories: write every step's state to this HDF5 file (see
            ``evaluation.trajectories``).
        policy_name, run_id: labels for the result (default: the policy's ``name``).
        progress: called after each step with (finished, episodes).

    Raises:
        SpecError: bad specs, device or episode count.
    """
    if episodes < 1:
        raise SpecError(f"episodes {episodes}", "must be at least 1", "pass --episodes 1 or more")
    if seed < 0:
        raise SpecError(f"seed {seed}", "must not be negative", "pass --seed 0 or more")
    if seed + episodes - 1 > SEED_MAX:
        raise SpecError(f"seed {seed}", f"episode seeds past 2^63 - 1 for {episodes} episodes", "pass a smaller --seed")
    scenario_spec, formation_spec = resolve_pair(scenario, formation)
    check_batch(scenario_spec, formation_spec, episodes, where="eval", field="--episodes",
                trajectories=save_trajectories is not None)
    world = World(scenario_spec, formation_spec, episodes, device=resolve_device(device))
    attach = getattr(policy, "attach", None)
    if callable(attach):
        attach(world)
    seeds = torch.arange(seed, seed + episodes, dtype=torch.int64)
    records, recorder = rollout(world, policy, seeds, record=save_trajectories is not None, progress=progress)
    if recorder is not None:
        recorder.write(save_trajectories, _attrs(policy_name or _policy_label(policy), scenario, formation, episodes, seed,
                                                 scenario_spec))
    return EvalResult(
        policy=policy_name or _policy_label(policy),
        scenario=spec_label(scenario),
        formation=spec_label(formation),
        episodes=episodes,
        seed=seed,
        energy_model=scenario_spec.energy.model,
        records=records,
        metrics=summarize_records(records),
        encounters=encounter_summary(records),
        run_id=run_id,
        device=str(world.device),
    )


def rollout(
    world: World,
    policy: Policy,
    seeds: torch.Tensor,
    choices: torch.Tensor | None = None,
    *,
    record: bool = False,
    progress: ProgressCallback | None = None,
) -> tuple[dict[str, np.ndarray], TrajectoryRecorder | None]:
    """Fly ``policy`` over one episode per environment of ``world`` (episode seeds ``seeds`` (B,); ``choices``
    (B, 2) each env's members in a mixed world) until every episode has ended: the per-episode records, and with
    ``record`` the trajectories."""
    episodes = world.num_envs
    obs = world.reset(seeds) if choices is None else world.reset(seeds, choices)
    recorder = TrajectoryRecorder(world) if record else None
    finished = torch.zeros(episodes, dtype=torch.bool, device=world.device)
    records: dict[str, np.ndarray] = {}
    # the world ends every episode by T_max; the slack only guards against a world bug
    step_limit = world.max_steps + 2
    dtype = world.positions.dtype
    with torch.no_grad():
        for _ in range(step_limit):
            actions = torch.as_tensor(policy(obs)).to(device=world.device, dtype=dtype)
            actions = actions.masked_fill(finished[:, None, None], 0.0)
            result = world.step(actions)
            newly = result.done & ~finished
            if bool(newly.any()):
                _store(records, world.finished_metrics(newly), newly, episodes)
            if recorder is not None:
                recorder.record(finished)
            finished |= result.done
            if progress is not None:
                progress(int(finished.sum()), episodes)
            if bool(finished.all()):
                break
            obs = result.obs
        else:
            raise RuntimeError(f"{int((~finished).sum())} episodes did not end within {step_limit} steps")
    return records, recorder


def _store(records: dict[str, np.ndarray], values: dict[str, torch.Tensor], mask: torch.Tensor, episodes: int) -> None:
    """Scatter the per-episode values of the envs in ``mask`` (B,) into ``records`` (B,) arrays."""
    index = mask.cpu().numpy()
    for key, value in values.items():
        array = value.detach().cpu().numpy()
        if key not in records:
            fill = 0 if np.issubdtype(array.dtype, np.integer) else math.nan
            records[key] = np.full(episodes, fill, dtype=array.dtype)
        records[key][index] = array


def _policy_label(policy: Policy) -> str:
    return str(getattr(policy, "name", None) or type(policy).__name__)


def _attrs(policy: str, scenario: Any, formation: Any, episodes: int, seed: int, scenario_spec: Any) -> dict[str, Any]:
    return {
        "policy": policy,
        "scenario": spec_label(scenario),
        "formation": spec_label(formation),
        "episodes": episodes,
        "seed": seed,
        "energy_model": scenario_spec.energy.model,
        "dt": scenario_spec.episode.dt,
    }


def write_eval_records(path: Path, result: EvalResult) -> None:
    """Write the per-episode records to HDF5 atomically: one dataset ``(episodes,)`` per key, labels as attrs.

    Root attrs: ``format="ldectl.eval"``, ``format_version``, ``policy``,
    ``run_id`` (empty if none), ``scenario``, ``formation``, ``seed``,
    ``episodes``, ``energy_model``. No pickled objects.
    """
    import h5py

    path = Path(path)
    # a temporary file of a unique name, renamed into place: a full disk or a crash leaves no partial file
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        with writing(path, "write the evaluation records"):
            path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(tmp, "w") as f:
                _write_records(f, result)
            fsync_file(tmp)
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def _write_records(f: Any, result: EvalResult) -> None:
    f.attrs["format"] = EVAL_FORMAT
    f.attrs["format_version"] = EVAL_FORMAT_VERSION
    f.attrs["policy"] = result.policy
    f.attrs["run_id"] = result.run_id or ""
    f.attrs["scenario"] = result.scenario
    f.attrs["formation"] = result.formation
    f.attrs["seed"] = result.seed
    f.attrs["episodes"] = result.episodes
    f.attrs["energy_model"] = result.energy_model
    for key, values in result.records.items():
        f.create_dataset(key, data=np.asarray(values))


def read_eval_records(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The attrs and per-episode records written by :func:`write_eval_records`."""
    import h5py

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != EVAL_FORMAT:
            raise SpecError(str(path), "not an ldectl eval file", "pass a file written by write_eval_records")
        check_declared_size(f, Path(path).stat().st_size, str(path))
        attrs = {key: (value.item() if hasattr(value, "item") else value) for key, value in f.attrs.items()}
        records = {key: f[key][()] for key in f.keys() if isinstance(f[key], h5py.Dataset)}
    return attrs, records
