"""`ldectl tune`: the space spec, trials as runs, pruning, two workers, a killed study, presets."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.specs.loading import load_file
from ldectl.specs.resolve import TrainOverrides, resolve_experiment
from ldectl.specs.tune import applicable_space
from ldectl.store.registry import Registry
from ldectl.tune.study import journal_path, open_study, sampler_seed, trial_label
from ldectl.tune.trial import base_experiment, run_trial
from ldectl.tune.workers import TuneRequest, load_space, run_local

pytestmark = pytest.mark.usefixtures("one_thread")
runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]

TINY_SPACE = {
    "spec_version": 1,
    "name": "tiny",
    "base": {
        "scenario": {"name": "tiny", "goal": [8.0, 8.0, 3.0], "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]},
                     "episode": {"t_max": 2.0}},
        "formation": "diamond-9",
        "algorithm": {"kind": "lde-maddpg", "batch_size": 32, "buffer_size": 2000, "actor_hidden": [32], "critic_hidden": [32],
                      "embed_dim": 16, "gat_layers": 1, "gat_heads": 1},
        "training": {"num_envs": 8, "warmup_steps": 48, "updates_per_step": 0.5, "eval_every": 80, "eval_episodes": 4,
                     "checkpoint_every": 80, "log_every": 80},
        "device": "cpu",
    },
    "space": {
        "algorithm.lr_actor": {"kind": "log_uniform", "low": 1e-4, "high": 1e-2},
        "algorithm.beta": {"kind": "uniform", "low": 0.0, "high": 1.0, "algos": ["lde-maddpg"]},
        "algorithm.actor_hidden": {"kind": "categorical", "choices": [[16], [32]]},
    },
    "objective": {"episodes": 4, "seed": 3_000_000},
    "budget": {"trials": 2, "frames_per_trial": 160},
    "pruning": {"pruner": "none"},
}


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def write_space(tmp_path: Path, **changes: object) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(yaml.safe_dump({**TINY_SPACE, **changes}))
    return path


def test_shipped_spaces_validate_and_bad_paths_are_refused(tmp_path):
    shipped = sorted((REPO / "tune").glob("*.yaml"))
    assert shipped
    result = invoke("validate", *map(str, shipped))
    assert result.exit_code == 0, result.output
    bad = write_space(tmp_path, space={"algorithm.not_a_field": {"kind": "uniform", "low": 0.0, "high": 1.0}})
    result = invoke("validate", str(bad))
    assert result.exit_code == 3
    assert "not_a_field" in result.output and "no such field" in result.output
    bad = write_space(tmp_path, space={"algorithm.beta": {"kind": "uniform", "low": 0.0, "high": 1.0, "algos": ["nope"]}})
    assert invoke("validate", str(bad)).exit_code == 3
    bad = write_space(tmp_path, space={"algorithm.lr_actor": {"kind": "log_uniform", "low": 0.01, "high": 0.001}})
    assert invoke("validate", str(bad)).exit_code == 3
    bad = write_space(tmp_path, objective={"seed": 1_000_000})  # the held-out evaluation seeds
    result = invoke("validate", str(bad))
    assert result.exit_code == 3 and "overlap" in result.output


def test_the_tuning_docs_quote_the_spec_defaults():
    from ldectl.specs.tune import TuneSpec

    rows = {line.split("|")[1].strip(" `"): line for line in (REPO / "docs" / "tuning.md").read_text().splitlines()
            if line.startswith("| `")}
    defaults = TuneSpec.model_validate({"name": "x", "space": {"algorithm.tau": {"kind": "uniform", "low": 0.0, "high": 1.0}}})
    for section in ("budget", "pruning", "sampler", "objective"):
        model = getattr(defaults, section)
        quoted = re.findall(r"`(\w+)` \(([\d,]+)", rows[section])
        assert quoted, section
        for field, number in quoted:
            assert int(number.replace(",", "")) == getattr(model, field), f"{section}.{field}"


def test_each_learner_gets_the_fields_it_has():
    spec = load_space(REPO / "tune" / "maddpg-family.yaml")
    lde, gat, plain = (set(applicable_space(spec, a)) for a in ("lde-maddpg", "gat-maddpg", "maddpg"))
    assert {"algorithm.beta", "algorithm.lam"} <= lde
    assert not {"algorithm.beta", "algorithm.lam"} & (gat | plain)
    assert lde - {"algorithm.beta", "algorithm.lam"} == gat == plain


def test_trials_are_runs_of_the_registry_and_export_feeds_train_preset(tmp_path):
    space = write_space(tmp_path)
    reg = tmp_path / "reg"
    result = invoke("tune", str(space), "--registry", str(reg), "--json")
    assert result.exit_code == 0, result.output
    status = json.loads(result.stdout)
    assert status["study"] == "tiny-lde-maddpg" and status["states"] == {"complete": 2}
    registry = Registry(reg)
    labels = sorted(r["name"] for r in registry.list_runs())
    assert labels == [trial_label("tiny-lde-maddpg", 0), trial_label("tiny-lde-maddpg", 1)]
    for trial in status["trials"]:
        run = registry.get(trial["label"])
        assert run.id == trial["run_id"] and run.manifest["status"] == "finished"
        assert run.manifest["evals"], "the objective's evaluation is stored under the run"
        stored = run.spec_text()
        assert f"lr_actor: {trial['params']['algorithm.lr_actor']}" in stored
    shown = json.loads(invoke("tune", "status", "tiny-lde-maddpg", "--registry", str(reg), "--json").stdout)
    assert shown["best"]["number"] in (0, 1)
    out = tmp_path / "best.yaml"
    result = invoke("tune", "export", "tiny-lde-maddpg", "--preset", "tiny-best", "--out", str(out), "--registry", str(reg), "--json")
    assert result.exit_code == 0, result.output
    preset = yaml.safe_load(out.read_text())
    assert preset["study"]["budget"] == {"trials": 2, "frames_per_trial": 160}
    spec = resolve_experiment(None, TrainOverrides(algo="maddpg", preset=str(out)))
    assert spec.algorithm.kind == "lde-maddpg"  # the preset's learner
    assert spec.algorithm.lr_actor == shown["best"]["params"]["algorithm.lr_actor"]
    assert spec.algorithm.actor_hidden == shown["best"]["params"]["algorithm.actor_hidden"]
    assert invoke("tune", "status", "no-such-study", "--registry", str(reg)).exit_code == 5


@pytest.mark.parametrize("path", sorted((REPO / "ldectl" / "library" / "presets").glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_tuned_presets_set_their_values_and_record_their_study(path):
    preset = yaml.safe_load(path.read_text())
    spec = resolve_experiment(None, TrainOverrides(preset=path.stem))
    assert spec.algorithm.kind == preset["algorithm"]
    data = spec.model_dump(mode="json")
    for dotted, value in preset["values"].items():
        here = data
        for part in dotted.split("."):
            here = here[part]
        assert here == value, dotted
    assert preset["study"]["budget"]["frames_per_trial"] > 0 and preset["study"]["objective"]["scenarios"]


def test_a_pruned_trial_stops_early_and_is_marked(tmp_path):
    spec = load_space(write_space(tmp_path))
    registry = Registry(tmp_path / "reg")
    study = open_study(registry, "prune-me", spec)
    study.pruner = optuna.pruners.ThresholdPruner(lower=2.0)  # no score reaches 2: prune at the first report
    trial = study.ask({"algorithm.lr_actor": optuna.distributions.FloatDistribution(1e-4, 1e-3, log=True)})
    frozen = study.get_trials(deepcopy=False)[trial.number]
    status = run_trial(study, frozen, spec=spec, base=base_experiment(spec, "lde-maddpg", tmp_path), registry=registry,
                       device="cpu", should_stop=lambda: False)
    assert status == "pruned"
    assert study.get_trials()[0].state == optuna.trial.TrialState.PRUNED
    run = registry.get(trial_label("prune-me", 0))
    assert run.manifest["status"] == "pruned" and run.manifest["frames"] == 80  # stopped at the first evaluation


def test_two_workers_share_a_study_without_running_a_trial_twice(tmp_path):
    space = write_space(tmp_path, budget={"trials": 4, "frames_per_trial": 160})
    status = run_local(TuneRequest(str(space), None, None, str(tmp_path / "reg"), "cpu"), jobs=2, should_stop=lambda: False)
    assert status["states"] == {"complete": 4}
    assert sorted(t["number"] for t in status["trials"]) == [0, 1, 2, 3]
    drawn = [t["params"]["algorithm.lr_actor"] for t in status["trials"]]
    assert len(set(drawn)) == 4  # workers started together draw different trials, not the same random ones
    runs = Registry(tmp_path / "reg").list_runs()
    names = [r["name"] for r in runs]
    assert len(runs) == 4 and len(set(names)) == 4


def test_a_study_starts_with_the_learners_defaults_and_samples_a_default_outside_its_range(tmp_path):
    space = dict(TINY_SPACE["space"], **{"algorithm.lr_critic": {"kind": "log_uniform", "low": 2e-3, "high": 1e-2}})
    path = write_space(tmp_path, space=space, budget={"trials": 2, "frames_per_trial": 80})
    status = run_local(TuneRequest(str(path), None, None, str(tmp_path / "reg"), "cpu"), jobs=1, should_stop=lambda: False)
    base = base_experiment(load_space(path), "lde-maddpg", tmp_path)
    first, second = sorted(status["trials"], key=lambda t: t["number"])
    assert first["baseline"] and not second["baseline"]
    assert first["params"]["algorithm.lr_actor"] == base.algorithm.lr_actor
    assert first["params"]["algorithm.beta"] == base.algorithm.beta
    assert first["params"]["algorithm.actor_hidden"] == base.algorithm.actor_hidden
    assert base.algorithm.lr_critic < 2e-3 <= first["params"]["algorithm.lr_critic"]  # outside: sampled instead
    again = run_local(TuneRequest(str(path), None, 3, str(tmp_path / "reg"), "cpu"), jobs=1, should_stop=lambda: False)
    assert sum(t["baseline"] for t in again["trials"]) == 1  # a resumed study does not queue it twice


def test_sampler_seeds_differ_by_worker_and_session_but_start_at_the_spaces_seed():
    assert sampler_seed(7, 0, 0) == 7
    seeds = {sampler_seed(7, started, worker) for started in (0, 1, 2, 5) for worker in range(4)}
    assert len(seeds) == 16


def test_a_killed_tune_resumes_and_loses_no_finished_trial(tmp_path):
    space = write_space(tmp_path, budget={"trials": 3, "frames_per_trial": 240})
    reg = tmp_path / "reg"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "ldectl", "tune", str(space), "--registry", str(reg)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    name = "tiny-lde-maddpg"
    deadline = time.monotonic() + 120
    finished: list = []
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
            if journal_path(Registry(reg), name).is_file():
                trials = open_study(Registry(reg), name).get_trials()
                finished = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
                if finished and any(t.state == optuna.trial.TrialState.RUNNING and t.user_attrs.get("run_id") for t in trials):
                    break
        assert finished, "no trial finished in time"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = {t.number: (t.value, t.params) for t in finished}
    status = run_local(TuneRequest(str(space), None, None, str(reg), "cpu"), jobs=1, should_stop=lambda: False)
    after = {t["number"]: t for t in status["trials"]}
    assert status["states"] == {"complete": 3}
    for number, (value, _params) in before.items():
        assert after[number]["value"] == value
    runs = Registry(reg).list_runs()
    assert len({r["name"] for r in runs}) == len(runs) == 3  # the killed trial's run was resumed, not duplicated
    drawn = [t["params"]["algorithm.lr_actor"] for t in status["trials"]]
    assert len(set(drawn)) == 3  # the restarted tune does not draw the first session's trials again
    kind, _ = load_file(space)
    assert kind == "tune"


@pytest.mark.parametrize("algo", ["mappo", "qmix"])
def test_on_policy_and_value_based_learners_tune_by_the_same_protocol(tmp_path, algo):
    space = write_space(tmp_path, space={"algorithm.gamma": {"kind": "categorical", "choices": [0.95, 0.99]},
                                         "algorithm.shaping.far_gain": {"kind": "uniform", "low": 0.0, "high": 0.2}},
                        budget={"trials": 1, "frames_per_trial": 320})
    status = run_local(TuneRequest(str(space), algo, None, str(tmp_path / "reg"), "cpu"), jobs=1, should_stop=lambda: False)
    assert status["study"] == f"tiny-{algo}" and [t["state"] for t in status["trials"]] == ["complete"]
    run = Registry(tmp_path / "reg").get(status["trials"][0]["run_id"])
    assert run.manifest["algo"] == algo and run.manifest["status"] == "finished"
    assert isinstance(status["trials"][0]["value"], float)


def test_sigterm_to_a_tune_of_several_workers_stops_every_worker_with_its_trial_kept(tmp_path):
    space = write_space(tmp_path, budget={"trials": 4, "frames_per_trial": 40_000})  # far longer than the test waits
    reg = tmp_path / "reg"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "ldectl", "tune", str(space), "--jobs", "2", "--registry", str(reg)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    name = "tiny-lde-maddpg"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            time.sleep(0.5)
            runs = Registry(reg).list_runs() if (reg / "runs").is_dir() else []
            if len([r for r in runs if r.get("status") == "running"]) == 2:
                break
        proc.send_signal(signal.SIGTERM)  # to the parent alone, as a job scheduler sends it
        proc.wait(timeout=90)  # the workers checkpoint their trials and stop, long before those trials would end
    finally:
        if proc.poll() is None:
            proc.kill()
    runs = Registry(reg).list_runs()
    assert len(runs) == 2 and all(r["status"] == "interrupted" for r in runs)  # both workers stopped, checkpointed
    trials = open_study(Registry(reg), name).get_trials()
    assert all(t.state != optuna.trial.TrialState.FAIL for t in trials)
