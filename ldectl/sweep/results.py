"""What ``ldectl report`` shows, gathered from the registry: the ``report --json`` object.

Per grid role:

- ``comparison``: per scenario, each learner's collision and completion
  rates over seeds (IQM, bootstrap CI, the per-seed values); the
  random-scenario table (flight time, energy, completion, collision,
  response time); aggregates over scenarios after rliable (stratified
  bootstrap IQM, probability of improvement of the first learner over each
  other one, performance profiles);
- ``ablation``: per scenario, each reward preset's response time and completion;
- ``generalisation``: completion and collision on each evaluated swarm size;
- every grid: learning curves per training scenario and series, banded over seeds.

A *series* is what a grid compares: the learner, the reward preset, or the
values of the grid's other axes. The reference controllers (``references``
of the sweep, by default ``straight`` and ``apf``) are flown here on the
same episode sets (they are cheap and stored nowhere). The paper's numbers
(``ldectl/library/paper_results.yaml``) sit beside ours. Cells not finished
are listed in ``missing``; what they have stored already is used.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ldectl.evaluation.aggregate import aggregate_iqm, improvement_probability, performance_profile
from ldectl.evaluation.stats import HIGHER_IS_BETTER, seed_group_summary
from ldectl.specs.cells import Cell, PlannedEval, Sweep, load_sweep
from ldectl.store.registry import Registry, Run
from ldectl.sweep.curves import CURVES, band, first_positive_episode, run_series
from ldectl.sweep.jobs import run_key, stored_eval
from ldectl.sweep.state import cell_states, runs_by_key

SCENARIO_METRICS = ("collision_rate", "completion_rate")
RANDOM_METRICS = ("flight_time_s", "energy_kj", "completion_rate", "collision_rate", "response_time_s")
ABLATION_METRICS = ("response_time_s", "completion_rate")
SIZE_METRICS = ("completion_rate", "collision_rate")
PROFILE_TAUS = tuple(np.linspace(0.0, 1.0, 21).round(3).tolist())
"""Thresholds of the performance profiles (rates, 0 to 1 in steps of 0.05)."""

Progress = Callable[[str], None]


def paper_claims() -> list[dict[str, Any]]:
    """The paper's reported numbers (``ldectl/library/paper_results.yaml``)."""
    text = (resources.files("ldectl") / "library" / "paper_results.yaml").read_text(encoding="utf-8")
    return list(yaml.safe_load(text)["claims"])


def series_of(cell: Cell) -> str:
    """What a cell's grid compares it by: its values other than seed and scenario, else the learner."""
    parts = [str(v) for k, v in cell.values.items() if k not in ("seed", "scenario")]
    return " ".join(parts) if parts else cell.algo


def gather_report(
    path: Path, *, registry: Path | None = None, device: str = "auto", progress: Progress | None = None
) -> dict[str, Any]:
    """The report's numbers for the sweep at ``path`` (see the module docstring)."""
    sweep = load_sweep(path)
    reg = Registry(registry)
    runs = runs_by_key(reg)
    statuses = cell_states(sweep.cells, sweep.name, reg)
    evaluated: list[tuple[Cell, Run, dict[str, dict[str, Any]]]] = []
    for cell in sweep.cells:
        run = runs.get(run_key(cell, sweep.name))
        if run is not None:
            found = {p.key(): stored_eval(run, p) for p in cell.evals}
            evaluated.append((cell, run, {k: v for k, v in found.items() if v is not None}))
    flyer = _ReferenceFlyer(sweep, device, progress)
    claims = paper_claims()
    payload: dict[str, Any] = {
        "sweep": sweep.name, "path": str(path), "registry": str(reg.root), "references": list(sweep.spec.references),
        "cells": {"total": len(statuses), "finished": sum(s.state == "finished" for s in statuses),
                  "missing": [{"label": s.label, "state": s.state, "error": s.error} for s in statuses if s.state != "finished"]},
        "curves": _curves(evaluated),
    }
    by_role = {role: [e for e in evaluated if e[0].role == role] for role in ("comparison", "ablation", "generalisation")}
    if by_role["comparison"]:
        payload["comparison"] = _comparison(by_role["comparison"], flyer, claims)
    if by_role["ablation"]:
        payload["ablation"] = _ablation(by_role["ablation"], claims)
    if by_role["generalisation"]:
        payload["generalisation"] = _generalisation(by_role["generalisation"], flyer)
    payload["training"] = _training(evaluated, claims)
    return payload


# ----------------------------------------------------------------------------
# shared pieces


def _summaries(per_seed: dict[str, list[float]]) -> dict[str, Any]:
    """Seed-group summary (IQM, CI over seeds) of each metric, with the per-seed values."""
    return {metric: {**seed_group_summary(np.asarray(values, dtype=float)), "per_seed": values}
            for metric, values in per_seed.items()}


def _value(summary: dict[str, Any], metric: str) -> float:
    value = summary.get("summary", {}).get(metric)
    return float(value) if isinstance(value, (int, float)) and np.isfinite(value) else float("nan")


def _own_formation(cell: Cell, planned: PlannedEval) -> bool:
    return planned.formation == cell.formation


def _claims(claims: list[dict[str, Any]], part: str) -> list[dict[str, Any]]:
    return [c for c in claims if c["part"] == part]


def _ours_range(per_scenario: dict[str, dict[str, Any]], metric: str, subject: str, scenarios: Sequence[str]) -> dict[str, Any]:
    iqms = [per_scenario[s][subject][metric]["iqm"] for s in scenarios
            if subject in per_scenario.get(s, {}) and per_scenario[s][subject][metric]["iqm"] is not None]
    return {"range": [min(iqms), max(iqms)], "n_scenarios": len(iqms)} if iqms else {"range": None, "n_scenarios": 0}


# ----------------------------------------------------------------------------
# sections


def _comparison(cells: list[tuple[Cell, Run, dict]], flyer: _ReferenceFlyer, claims: list[dict[str, Any]]) -> dict[str, Any]:
    scenario_seeds: dict[str, dict[str, dict[str, list[float]]]] = {}  # scenario -> series -> metric -> per seed
    random_seeds: dict[str, dict[str, list[float]]] = {}
    sets: dict[str, tuple[Cell, PlannedEval]] = {}
    for cell, _, stored in cells:
        series = series_of(cell)
        for planned in cell.evals:
            meta = stored.get(planned.key())
            if planned.random:
                sets.setdefault("random", (cell, planned))
                if meta is not None:
                    for metric in RANDOM_METRICS:
                        random_seeds.setdefault(series, {}).setdefault(metric, []).append(_value(meta, metric))
            elif _own_formation(cell, planned):
                sets.setdefault(planned.scenario, (cell, planned))
                if meta is not None:
                    group = scenario_seeds.setdefault(planned.scenario, {}).setdefault(series, {})
                    for metric in SCENARIO_METRICS:
                        group.setdefault(metric, []).append(_value(meta, metric))
    order = list(dict.fromkeys(series_of(c) for c, _, _ in cells))
    scenarios = sorted(scenario_seeds, key=_scenario_order)
    per_scenario = {s: {name: _summaries(scenario_seeds[s][name]) for name in order if name in scenario_seeds[s]}
                    for s in scenarios}
    references = {key: flyer.fly(cell, planned, SCENARIO_METRICS if key != "random" else RANDOM_METRICS)
                  for key, (cell, planned) in sets.items()}
    tasks = {metric: {name: {s: scenario_seeds[s][name][metric] for s in scenarios if name in scenario_seeds[s]}
                      for name in order} for metric in SCENARIO_METRICS}
    aggregate = {metric: {name: aggregate_iqm(tasks[metric][name]) for name in order} for metric in SCENARIO_METRICS}
    improvement = {metric: {f"{order[0]} > {other}": improvement_probability(
        tasks[metric][order[0]], tasks[metric][other], HIGHER_IS_BETTER[metric]) for other in order[1:]}
        for metric in SCENARIO_METRICS} if len(order) > 1 else {}
    profiles = {metric: {name: performance_profile(tasks[metric][name], PROFILE_TAUS, HIGHER_IS_BETTER[metric])
                         for name in order} for metric in SCENARIO_METRICS}
    random_table = {name: _summaries(random_seeds[name]) for name in order if name in random_seeds}
    paper = []
    for claim in _claims(claims, "comparison"):
        paper.append({**claim, "ours": _ours_range(per_scenario, claim["metric"], claim["subject"], claim["scenarios"])})
    for claim in _claims(claims, "random"):
        summary = random_table.get(claim["subject"], {}).get(claim["metric"], {})
        paper.append({**claim, "ours": {"iqm": summary.get("iqm"), "ci95": summary.get("ci95"), "n_seeds": summary.get("n_seeds", 0)}})
    return {"series": order, "scenarios": scenarios, "per_scenario": per_scenario, "random": random_table,
            "references": references, "aggregate": aggregate, "improvement": improvement, "profiles": profiles, "paper": paper}


def _ablation(cells: list[tuple[Cell, Run, dict]], claims: list[dict[str, Any]]) -> dict[str, Any]:
    seeds: dict[str, dict[str, dict[str, list[float]]]] = {}
    for cell, _, stored in cells:
        preset = str(cell.values.get("reward") or cell.spec.scenario.reward.preset)
        for planned in cell.evals:
            meta = stored.get(planned.key())
            if meta is None or planned.random or not _own_formation(cell, planned):
                continue
            group = seeds.setdefault(planned.scenario, {}).setdefault(preset, {})
            for metric in ABLATION_METRICS:
                group.setdefault(metric, []).append(_value(meta, metric))
    scenarios = sorted(seeds, key=_scenario_order)
    presets = sorted({p for s in seeds.values() for p in s})
    per_scenario = {s: {p: _summaries(seeds[s][p]) for p in presets if p in seeds[s]} for s in scenarios}
    paper = [{**claim, "ours": _ours_range(per_scenario, claim["metric"], claim["subject"], scenarios)}
             for claim in _claims(claims, "ablation")]
    return {"presets": presets, "scenarios": scenarios, "per_scenario": per_scenario, "paper": paper}


def _generalisation(cells: list[tuple[Cell, Run, dict]], flyer: _ReferenceFlyer) -> dict[str, Any]:
    from ldectl.specs.loading import load_formation

    seeds: dict[str, dict[str, dict[str, list[float]]]] = {}
    sets: dict[str, tuple[Cell, PlannedEval]] = {}
    trained_on: set[str] = set()
    for cell, _, stored in cells:
        trained_on.add(cell.formation)
        for planned in cell.evals:
            if planned.random:
                continue
            sets.setdefault(planned.formation, (cell, planned))
            meta = stored.get(planned.key())
            if meta is None:
                continue
            group = seeds.setdefault(planned.formation, {}).setdefault(series_of(cell), {})
            for metric in SIZE_METRICS:
                group.setdefault(metric, []).append(_value(meta, metric))
    sizes = {}
    for formation, (cell, planned) in sets.items():
        model = cell.spec.formation if planned.formation_ref is None else load_formation(planned.formation_ref)
        sizes[formation] = int(model.n_slots)
    formations = sorted(sets, key=lambda f: (sizes[f], f))
    return {
        "trained_on": sorted(trained_on), "formations": formations, "drones": sizes,
        "per_formation": {f: {name: _summaries(v) for name, v in seeds.get(f, {}).items()} for f in formations},
        "references": {f: flyer.fly(*sets[f], SIZE_METRICS) for f in formations},
    }


def _curves(cells: list[tuple[Cell, Run, dict]]) -> dict[str, Any]:
    """Grid -> training scenario -> series -> curve -> band."""
    runs: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for cell, run, _ in cells:
        runs.setdefault((cell.grid, cell.scenario, series_of(cell)), []).append(run_series(run.read_metrics()))
    out: dict[str, Any] = {}
    for (grid, scenario, series), members in runs.items():
        entry = out.setdefault(grid, {}).setdefault(scenario, {})
        entry[series] = {name: band([m[name] for m in members if name in m]) for name in CURVES}
    return out


def _training(cells: list[tuple[Cell, Run, dict]], claims: list[dict[str, Any]]) -> dict[str, Any]:
    """When the swarm reward first turns positive, for runs of the paper's training setting (s7, diamond-9)."""
    rows = []
    for claim in _claims(claims, "training"):
        seen, episodes = set(), []
        for cell, run, _ in cells:
            if run.id in seen or cell.algo != claim["subject"] or (cell.scenario, cell.formation) != ("s7", "diamond-9"):
                continue
            seen.add(run.id)
            episodes.append(first_positive_episode(run.read_metrics()))
        finite = [e for e in episodes if e is not None]
        ours = seed_group_summary(np.asarray(finite, dtype=float)) if finite else None
        rows.append({**claim, "ours": {"runs": len(episodes), "never_positive": len(episodes) - len(finite), "summary": ours}})
    return {"paper": rows}


def _scenario_order(name: str) -> tuple[int, str]:
    return (int(name[1:]), name) if name[:1] == "s" and name[1:].isdigit() else (10**6, name)


class _ReferenceFlyer:
    """Flies the sweep's reference controllers on an episode set once, and remembers the summaries."""

    def __init__(self, sweep: Sweep, device: str, progress: Progress | None) -> None:
        self.names = list(sweep.spec.references)
        self.device, self.progress = device, progress
        self._done: dict[tuple[str, str], dict[str, Any]] = {}

    def fly(self, cell: Cell, planned: PlannedEval, metrics: Sequence[str]) -> dict[str, Any]:
        from ldectl.evaluation.policies import resolve_policy
        from ldectl.evaluation.runner import evaluate
        from ldectl.specs.loading import load_formation, load_scenario

        scenario = load_scenario(planned.scenario_ref or "random") if planned.random or planned.scenario_ref else cell.spec.scenario
        formation = load_formation(planned.formation_ref) if planned.formation_ref else cell.spec.formation
        out = {}
        for name in self.names:
            key = (name, f"{cell.scenario}|{planned.key()}")
            if key not in self._done:
                if self.progress is not None:
                    self.progress(f"flying {name} on {planned.scenario} / {planned.formation} ({planned.episodes} episodes)")
                policy = resolve_policy(name, scenario, device=self.device).policy
                result = evaluate(policy, scenario, formation, planned.episodes, planned.seed, device=self.device, policy_name=name)
                self._done[key] = {m: {k: result.metrics[m][k] for k in ("mean", "ci95", "n")} for m in result.metrics}
            out[name] = {m: self._done[key][m] for m in metrics if m in self._done[key]}
        return out
