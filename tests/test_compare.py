"""Tests for `ldectl compare` and ldectl.evaluation.compare: pairing, reuse, seed groups, JSON shape."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.evaluation import compare as cmp
from ldectl.evaluation.compare import (
    CompareRequest,
    EpisodeSet,
    RunnerBackend,
    group_by_seed,
    paired_metrics,
    run_compare,
)
from ldectl.evaluation.stats import HIGHER_IS_BETTER
from ldectl.specs import ExperimentSpec
from ldectl.specs.experiment import LdeMaddpgSpec
from ldectl.specs.loading import to_yaml
from ldectl.store.registry import Registry

SPEC9_METRICS = (
    "collision_rate", "drone_collision_rate", "obstacle_collision_rate", "episode_collision_rate", "completion_rate",
    "mission_success_rate", "timeout_rate", "flight_time_s", "arrival_time_s", "energy_kj", "swarm_energy_kj",
    "response_time_s", "unanswered_encounters", "formation_error_m", "min_separation_m", "min_clearance_m",
    "path_length_m", "boundary_violation_rate",
)
N_BOOT = 200  # enough for the tests' CIs, fast


def invoke(*args: str):
    result = CliRunner().invoke(app, list(args))
    return result


def make_run(registry: Registry, *, seed: int, algo_spec=None, name: str | None = None):
    spec = ExperimentSpec(seed=seed, name=name, algorithm=algo_spec or LdeMaddpgSpec())
    return registry.new_run(
        spec_text=to_yaml(spec), name=name, algo=spec.algorithm.kind, scenario="s7", formation="diamond-9", seed=seed
    )


class FakeBackend:
    """Records drawn from a per-entry generator; counts evaluations; stores nothing."""

    def __init__(self, offsets: dict[str, float] | None = None) -> None:
        self.offsets = offsets or {}
        self.evaluations = 0

    def controller_names(self):
        return ("straight", "apf")

    def checkpoint_key(self, run):
        return {}

    def identity(self, episode_set):
        return {}

    def evaluate(self, entry, episode_set):
        self.evaluations += 1
        rng = np.random.default_rng(abs(hash(entry.key)) % 2**32)
        n = episode_set.episodes
        shift = self.offsets.get(entry.label, 0.0)
        records = {
            "collision_rate": np.clip(rng.normal(0.2 + shift, 0.05, n), 0, 1),
            "completion_rate": np.clip(rng.normal(0.7 - shift, 0.05, n), 0, 1),
            "flight_time_s": rng.normal(20.0, 1.0, n),
            "seed": np.arange(episode_set.seed, episode_set.seed + n),
        }
        return records, entry.policy, None

    def store(self, entry, episode_set, result):
        return None

    def load(self, run, meta):
        raise AssertionError("the fake backend stores nothing")


# ----------------------------------------------------------------------------
# the statistics as compare uses them


def test_entry_against_itself_has_zero_difference_and_even_odds():
    rng = np.random.default_rng(3)
    records = {"collision_rate": rng.random(30), "completion_rate": rng.random(30), "flight_time_s": rng.normal(20, 2, 30)}
    paired = paired_metrics(records, records, n_boot=N_BOOT)
    assert set(paired) == set(records)
    for diff in paired.values():
        assert diff["mean_diff"] == 0.0
        assert diff["ci95"] == [0.0, 0.0]
        assert diff["prob_improvement"] == 0.5
        assert diff["n"] == 30


def test_swapping_entry_and_baseline_flips_the_sign():
    rng = np.random.default_rng(4)
    a = {"collision_rate": rng.random(40), "completion_rate": rng.random(40)}
    b = {"collision_rate": rng.random(40), "completion_rate": rng.random(40)}
    ab, ba = paired_metrics(a, b, n_boot=N_BOOT), paired_metrics(b, a, n_boot=N_BOOT)
    for metric in a:
        assert ab[metric]["mean_diff"] == pytest.approx(-ba[metric]["mean_diff"])
        lo, hi = ab[metric]["ci95"]
        assert [lo, hi] == pytest.approx([-ba[metric]["ci95"][1], -ba[metric]["ci95"][0]])
        assert ab[metric]["prob_improvement"] == pytest.approx(1.0 - ba[metric]["prob_improvement"])
        assert ab[metric]["higher_is_better"] is HIGHER_IS_BETTER[metric]


def test_direction_of_improvement_follows_the_metric():
    better = {"collision_rate": np.full(10, 0.1), "completion_rate": np.full(10, 0.9)}
    worse = {"collision_rate": np.full(10, 0.3), "completion_rate": np.full(10, 0.5)}
    paired = paired_metrics(better, worse, n_boot=N_BOOT)
    assert paired["collision_rate"]["mean_diff"] == pytest.approx(-0.2)
    assert paired["collision_rate"]["prob_improvement"] == 1.0  # lower collision rate is better
    assert paired["completion_rate"]["prob_improvement"] == 1.0


def test_seed_groups_and_metric_order_load_without_torch():
    # `plot curves` and the tables import this package; only evaluating flies, and needs torch
    code = "import sys, ldectl.evaluation.compare; print('torch' in sys.modules)"
    repo_root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=repo_root)
    assert result.stdout.strip() == "False"


# ----------------------------------------------------------------------------
# the real command on controllers


@pytest.fixture(scope="module")
def controllers_json() -> dict:
    result = invoke("compare", "straight", "apf", "--scenario", "s1", "--formation", "diamond-9", "--episodes", "8",
                    "--baseline", "apf", "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_compare_json_schema(controllers_json):
    payload = controllers_json
    assert payload["schema_version"] == 1
    assert (payload["scenario"], payload["formation"], payload["episodes"], payload["seed"]) == ("s1", "diamond-9", 8, 0)
    assert [e["entry"] for e in payload["entries"]] == ["straight", "apf"]
    for entry in payload["entries"]:
        assert set(entry) >= {"entry", "policy", "run_id", "algo", "metrics"}
        assert entry["run_id"] is None and entry["algo"] == entry["entry"]
        assert set(SPEC9_METRICS) <= set(entry["metrics"])
        assert "seed" not in entry["metrics"] and "steps" not in entry["metrics"]
        for summary in entry["metrics"].values():
            assert set(summary) == {"mean", "std", "ci95", "n"}
            if summary["mean"] is not None:
                assert summary["ci95"][0] <= summary["mean"] <= summary["ci95"][1]
    assert payload["groups"] == []
    assert payload["baseline"] == "apf"
    assert list(payload["paired"]) == ["straight"]
    diff = payload["paired"]["straight"]["collision_rate"]
    assert set(diff) == {"mean_diff", "ci95", "prob_improvement", "n", "higher_is_better"}
    straight, apf = (e["metrics"]["collision_rate"]["mean"] for e in payload["entries"])
    assert diff["mean_diff"] == pytest.approx(straight - apf)
    assert diff["n"] == 8


def test_entries_fly_the_same_episodes(controllers_json):
    # the same flags give the same episodes: straight is deterministic, so a rerun reproduces it exactly
    again = invoke("compare", "straight", "--scenario", "s1", "--formation", "diamond-9", "--episodes", "8", "--json")
    assert again.exit_code == 0, again.output
    first = controllers_json["entries"][0]["metrics"]
    assert json.loads(again.stdout)["entries"][0]["metrics"] == first


def test_compare_table_and_plot(tmp_path):
    out = tmp_path / "bars.png"
    result = invoke("compare", "straight", "apf", "--scenario", "s1", "--episodes", "4", "--baseline", "straight",
                    "--plot", str(out))
    assert result.exit_code == 0, result.output
    assert "collision_rate" in result.stdout and "paired against straight" in result.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["straight", "--scenario", "s1", "--random", "4"], 2, "--random and --scenario"),
        (["straight", "--random", "4", "--episodes", "5"], 2, "--random 4"),
        (["no-such-run", "--episodes", "2"], 5, "registry not found"),  # exit 5 in every command
        (["straight", "--scenario", "nowhere", "--episodes", "2"], 3, "scenario 'nowhere'"),
        (["straight", "--metric", "speed"], 2, "unknown metric speed"),
        (["straight", "--checkpoint", "first"], 2, "checkpoint 'first'"),
    ],
)
def test_compare_errors(args, code, message, tmp_path):
    result = invoke("compare", *args, "--registry", str(tmp_path / "reg"))
    assert result.exit_code == code, result.output
    assert result.stderr.startswith("Error: ") and message in result.stderr
    assert result.stdout == ""


def test_unknown_run_in_an_existing_registry(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    make_run(registry, seed=0)
    result = invoke("compare", "straight", "ghost", "--episodes", "2", "--registry", str(registry.root))
    assert result.exit_code == 5, result.output
    assert "run 'ghost' not found" in result.stderr


# ----------------------------------------------------------------------------
# stored evaluations of runs are reused


class CountingBackend(RunnerBackend):
    """The real store and load, with runs flown by the `apf` controller (no trained policy needed)."""

    def __init__(self, registry):
        super().__init__(registry, device="cpu")
        self.evaluations = 0  # of runs
        self.controller_evaluations = 0

    def checkpoint_key(self, run):  # a stand-in checkpoint file: these runs never trained
        path = run.dir / "checkpoints" / "step_0.h5"
        if not path.exists():
            path.write_bytes(b"stand-in")
        return {"checkpoint": "best", "checkpoint_file": "checkpoints/step_0.h5"}

    def evaluate(self, entry, episode_set):
        if entry.run is None:
            self.controller_evaluations += 1
            return super().evaluate(entry, episode_set)
        self.evaluations += 1
        from ldectl.evaluation.policies import evaluate_named

        result = evaluate_named("apf", scenario=episode_set.scenario, formation=episode_set.formation,
                                episodes=episode_set.episodes, seed=episode_set.seed, device="cpu")
        return cmp.metric_records(result.records), result.policy, result


def test_stored_evaluation_is_reused(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, seed=0, name="fake-lde")
    backend = CountingBackend(registry)
    request = CompareRequest(["fake-lde", "straight"], scenario="s1", formation="diamond-9", episodes=4, seed=0)

    first = run_compare(request, registry=registry, backend=backend, n_boot=N_BOOT)
    assert (backend.evaluations, backend.controller_evaluations) == (1, 1)
    evals = run.refresh()["evals"]
    assert len(evals) == 1
    assert evals[0]["scenario"] == "s1" and evals[0]["episodes"] == 4 and evals[0]["seed"] == 0
    assert (run.dir / evals[0]["path"]).is_file()
    assert first["entries"][0]["reused"] is False and first["entries"][0]["eval_id"] == evals[0]["eval_id"]

    second = run_compare(request, registry=registry, backend=backend, n_boot=N_BOOT)
    assert (backend.evaluations, backend.controller_evaluations) == (1, 2)  # controllers are never stored
    assert len(run.refresh()["evals"]) == 1
    assert second["entries"][0]["reused"] is True
    assert second["entries"][0]["metrics"] == first["entries"][0]["metrics"]

    # another episode set is another evaluation
    run_compare(CompareRequest(["fake-lde"], scenario="s1", formation="diamond-9", episodes=4, seed=1),
                registry=registry, backend=backend, n_boot=N_BOOT)
    assert backend.evaluations == 2
    assert len(run.refresh()["evals"]) == 2


def test_defaults_come_from_the_runs(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    make_run(registry, seed=0, name="a")
    payload = run_compare(CompareRequest(["a"], episodes=3), registry=registry, backend=FakeBackend(), n_boot=N_BOOT)
    assert (payload["scenario"], payload["formation"]) == ("s7", "diamond-9")


# ----------------------------------------------------------------------------
# seed groups


def test_runs_that_differ_only_by_seed_are_grouped(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    seeds = [make_run(registry, seed=s, name=f"lde-s{s}") for s in range(3)]
    other_lr = make_run(registry, seed=0, algo_spec=LdeMaddpgSpec(lr_actor=3e-4), name="lde-lr")
    other_lr_2 = make_run(registry, seed=1, algo_spec=LdeMaddpgSpec(lr_actor=3e-4), name="lde-lr-1")
    from ldectl.specs.experiment import MaddpgSpec

    maddpg = make_run(registry, seed=0, algo_spec=MaddpgSpec(), name="maddpg-s0")
    runs = [*seeds, other_lr, maddpg, other_lr_2]
    groups = group_by_seed(runs)
    assert [[r.id for r in g] for g in groups] == [[r.id for r in seeds], [other_lr.id, other_lr_2.id]]
    assert group_by_seed([seeds[0], maddpg]) == []


def test_group_summary_in_the_payload(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    for s in range(4):
        make_run(registry, seed=s, name=f"lde-s{s}")
    backend = FakeBackend()
    refs = [f"lde-s{s}" for s in range(4)] + ["apf"]
    payload = run_compare(CompareRequest(refs, scenario="s1", episodes=10), registry=registry, backend=backend, n_boot=N_BOOT)
    assert backend.evaluations == 5
    (group,) = payload["groups"]
    assert group["members"] == refs[:4]
    assert group["seeds"] == [0, 1, 2, 3]
    assert group["label"] == "lde-maddpg (4 seeds)"
    per_seed = [e["metrics"]["collision_rate"]["mean"] for e in payload["entries"][:4]]
    assert group["per_seed"]["collision_rate"] == pytest.approx(per_seed)
    summary = group["metrics"]["collision_rate"]
    assert set(summary) == {"iqm", "mean", "ci95", "n_seeds"}
    assert summary["n_seeds"] == 4
    assert summary["iqm"] == pytest.approx(np.mean(sorted(per_seed)[1:3]))
    assert summary["ci95"][0] <= summary["iqm"] <= summary["ci95"][1]

    from rich.console import Console

    from ldectl.report.tables import compare_table

    def headers(per_seed_rows: bool) -> list[str]:
        return [str(c.header) for c in compare_table(payload, per_seed=per_seed_rows).columns]

    assert headers(False) == ["metric", "lde-maddpg (4 seeds)\nIQM over seeds", "apf"]
    assert len(headers(True)) == 7  # metric, the group, its four seeds, apf
    Console(file=open(Path(tmp_path) / "table.txt", "w"), width=200).print(compare_table(payload, per_seed=True))


def test_all_paper_runs_every_paper_scenario():
    backend = FakeBackend()
    payload = run_compare(CompareRequest(["straight", "apf"], scenario="all-paper", episodes=3, baseline="apf"),
                          backend=backend, n_boot=N_BOOT)
    assert list(payload["scenarios"]) == [f"s{i}" for i in range(1, 9)]
    assert backend.evaluations == 16
    for name, single in payload["scenarios"].items():
        assert single["scenario"] == name and single["episodes"] == 3
        assert [e["entry"] for e in single["entries"]] == ["straight", "apf"]
        assert "straight" in single["paired"]

    from ldectl.report.tables import scenarios_table

    table = scenarios_table(payload, "collision_rate")
    assert [str(c.header) for c in table.columns] == ["entry", *payload["scenarios"]]
    assert table.row_count == 3  # straight, apf, and the paired row of straight against apf


def test_episode_set_validation():
    with pytest.raises(Exception, match="positive integer"):
        EpisodeSet("s1", "diamond-9", 0, 0)
    assert EpisodeSet("s1", "diamond-9", 4, 2).matches(
        {"scenario": "s1", "formation": "diamond-9", "episodes": 4, "seed": 2, "random": False}
    )
    assert not EpisodeSet("s1", "diamond-9", 4, 2).matches({"scenario": "s1", "formation": "diamond-9", "episodes": 4, "seed": 3})


def test_an_eval_recorded_by_ldectl_eval_is_reused_while_its_checkpoint_stands(tmp_path):
    import os

    from ldectl.evaluation.policies import evaluate_named
    from ldectl.evaluation.runner import write_eval_records

    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, seed=0, name="evaled")
    backend = CountingBackend(registry)
    checkpoint = run.dir / backend.checkpoint_key(run)["checkpoint_file"]
    result = evaluate_named("apf", scenario="s1", formation="diamond-9", episodes=3, seed=0, device="cpu")
    eval_id, path = run.new_eval_path()
    write_eval_records(path, result)
    # the entry `ldectl eval` writes: the pointer name, no file, no spec hashes
    run.record_eval(eval_id, path, {"scenario": "s1", "formation": "diamond-9", "episodes": 3, "seed": 0, "random": False,
                                    "checkpoint": "best", "summary": {}})
    request = CompareRequest(["evaled"], scenario="s1", formation="diamond-9", episodes=3)

    payload = run_compare(request, registry=registry, backend=backend, n_boot=N_BOOT)
    assert payload["entries"][0]["reused"] is True and backend.evaluations == 0

    future = checkpoint.stat().st_mtime + 3600  # the best checkpoint was rewritten after the eval
    os.utime(checkpoint, (future, future))
    payload = run_compare(request, registry=registry, backend=backend, n_boot=N_BOOT)
    assert payload["entries"][0]["reused"] is False and backend.evaluations == 1


# ----------------------------------------------------------------------------
# a real (one-step) trained run, end to end


SHORT_S1 = """\
spec_version: 1
name: s1-short
description: "S1 cut to 2 s, so a test flies 20 steps per episode."
episode: {t_max: 2.0}
obstacles:
  - position: [30, 30, 60]
"""


@pytest.fixture(scope="module")
def trained_registry(tmp_path_factory) -> tuple[Registry, Path]:
    """A run trained for one step on a 2-second S1 with five drones: a real checkpoint in seconds."""
    from ldectl.specs.experiment import BudgetSpec, TrainingSpec
    from ldectl.training.run import train

    folder = tmp_path_factory.mktemp("trained")
    scenario = folder / "s1-short.yaml"
    scenario.write_text(SHORT_S1)
    registry = Registry(folder / "reg")
    spec = ExperimentSpec(
        scenario=str(scenario), formation="line-5", seed=0, name="one-step", budget=BudgetSpec(steps=2), device="cpu",
        training=TrainingSpec(num_envs=2, warmup_steps=100, eval_every=1000, eval_episodes=1, checkpoint_every=1000),
        algorithm=LdeMaddpgSpec(batch_size=8, buffer_size=100),
    )
    assert train(spec, registry=registry).status == "finished"
    return registry, scenario


def test_trained_run_is_evaluated_once_and_then_reused(trained_registry):
    registry, scenario = trained_registry
    args = ["compare", "one-step", "apf", "--scenario", str(scenario), "--formation", "line-5", "--episodes", "3",
            "--baseline", "apf", "--device", "cpu", "--registry", str(registry.root), "--json"]
    first = invoke(*args)
    assert first.exit_code == 0, first.output
    run = registry.get("one-step")
    evals = run.refresh()["evals"]
    assert len(evals) == 1
    assert evals[0]["scenario"] == "s1-short" and evals[0]["formation"] == "line-5"
    assert evals[0]["checkpoint"] == "best" and evals[0]["checkpoint_file"].startswith("checkpoints/step_")
    payload = json.loads(first.stdout)
    entry = payload["entries"][0]
    assert payload["scenario"] == "s1-short"
    assert entry["run_id"] == run.id and entry["algo"] == "lde-maddpg" and entry["reused"] is False
    assert set(SPEC9_METRICS) <= set(entry["metrics"])

    second = invoke(*args)
    assert second.exit_code == 0, second.output
    assert len(run.refresh()["evals"]) == 1
    again = json.loads(second.stdout)
    assert again["entries"][0]["reused"] is True
    assert again["entries"][0]["metrics"] == entry["metrics"]
    assert again["paired"] == payload["paired"]


def test_a_run_trained_on_a_file_needs_the_file_named(trained_registry):
    registry, _ = trained_registry
    result = invoke("compare", "one-step", "--episodes", "2", "--registry", str(registry.root))
    assert result.exit_code == 2, result.output
    assert "from a file" in result.stderr and "--scenario PATH" in result.stderr


def test_trained_run_plots(trained_registry, tmp_path):
    registry, _ = trained_registry
    curves = tmp_path / "curves.png"
    result = invoke("plot", "curves", "one-step", "--out", str(curves), "--registry", str(registry.root))
    assert result.exit_code == 0, result.output
    assert curves.stat().st_size > 10_000
    trajectory = tmp_path / "trajectory.png"
    result = invoke("plot", "trajectory", "one-step", "--view", "top", "--out", str(trajectory), "--device", "cpu",
                    "--registry", str(registry.root), "--json")
    assert result.exit_code == 0, result.output
    written = json.loads(result.stdout)
    assert (written["scenario"], written["formation"]) == ("s1-short", "line-5")  # the run's own specs
    assert trajectory.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
