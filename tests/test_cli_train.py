"""`ldectl train`, `runs` and `eval RUN_ID`, invoked in-process on the real command group.

Runs train a tiny inline task for a few hundred frames: these tests check the
plumbing (JSON, registry files, exit codes, any-N evaluation), not learning.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.store.registry import Registry

TINY = {
    "scenario": {
        "name": "tiny",
        "goal": [8.0, 8.0, 3.0],
        "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]},
        "episode": {"t_max": 2.0},
    },
    "formation": "diamond-9",
    "algorithm": {"kind": "lde-maddpg", "batch_size": 32, "buffer_size": 2000, "actor_hidden": [32], "critic_hidden": [32],
                  "embed_dim": 16, "gat_layers": 1, "gat_heads": 1},
    "budget": {"steps": 160},
    "training": {"num_envs": 8, "warmup_steps": 48, "updates_per_step": 0.5, "eval_every": 80, "eval_episodes": 4,
                 "checkpoint_every": 10**9, "log_every": 80},
    "device": "cpu",
}

runner = CliRunner()


pytestmark = pytest.mark.usefixtures("one_thread")


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def tiny_config(tmp_path: Path, **changes: object) -> Path:
    path = tmp_path / f"tiny-{len(list(tmp_path.glob('tiny-*')))}.yaml"
    path.write_text(json.dumps({**TINY, **changes}))  # JSON is YAML
    return path


def train_json(tmp_path: Path, registry: Path, *extra: str, **changes: object) -> dict:
    result = invoke("train", "--config", str(tiny_config(tmp_path, **changes)), "--registry", str(registry), "--json", *extra)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One lde-maddpg run (diamond-9), shared by the read-only tests below."""
    tmp = tmp_path_factory.mktemp("trained")
    registry = tmp / "registry"
    return registry, train_json(tmp, registry, "--name", "tiny-run")


def test_train_json_lists_the_run_and_writes_an_hdf5_checkpoint(trained):
    registry, payload = trained
    assert payload["schema_version"] == 1
    assert payload["status"] == "finished" and payload["frames"] == 160
    assert {"run_id", "final_metrics", "best_score", "checkpoints"} <= payload.keys()
    assert 0.0 <= payload["final_metrics"]["completion_rate"] <= 1.0

    listed = json.loads(invoke("runs", "list", "--registry", str(registry), "--json").stdout)
    assert [r["run_id"] for r in listed["runs"]] == [payload["run_id"]]
    assert listed["runs"][0]["status"] == "finished" and listed["runs"][0]["name"] == "tiny-run"

    run_dir = registry / "runs" / payload["run_id"]
    checkpoints = sorted((run_dir / "checkpoints").glob("step_*.h5"))
    assert checkpoints
    with h5py.File(checkpoints[-1], "r") as f:
        assert f.attrs["format"] == "ldectl.checkpoint"
        assert str(f.attrs["format_version"]).startswith("1.")
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert {"train", "eval"} <= {r["kind"] for r in records}
    # beside the log, metrics.h5: one group per kind, one dataset per field, rebuilt when the run ended
    with h5py.File(run_dir / "metrics.h5", "r") as f:
        assert f.attrs["format"] == "ldectl.metrics" and f.attrs["records"] == len(records)
        for kind in {r["kind"] for r in records}:
            of_kind = [r for r in records if r["kind"] == kind]
            assert list(f[kind]["frames"][()]) == [r["frames"] for r in of_kind]
            assert list(f[kind]["wall_s"][()]) == [r["wall_s"] for r in of_kind]
    assert not (run_dir / "replay").exists() and payload["warnings"] == []  # finished: no replay left
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["threads"] == 1 and manifest["threads_source"] == "LDECTL_THREADS"  # set in conftest


def test_runs_show_and_reindex(trained):
    registry, payload = trained
    shown = json.loads(invoke("runs", "show", "tiny-run", "--registry", str(registry), "--json").stdout)
    assert shown["run_id"] == payload["run_id"] and shown["manifest"]["algo"] == "lde-maddpg"
    assert shown["last_eval"]["kind"] == "eval"
    assert json.loads(invoke("runs", "reindex", "--registry", str(registry), "--json").stdout)["runs"] == 1


def test_eval_a_run_on_random_scenarios_and_another_formation(trained):
    registry, payload = trained
    run_id = payload["run_id"]
    result = invoke("eval", run_id, "--random", "5", "--registry", str(registry), "--json")
    assert result.exit_code == 0, result.output
    body = json.loads(result.stdout)
    assert (body["run_id"], body["episodes"], body["scenario"]) == (run_id, 5, "random")
    assert "completion_rate" in body["metrics"]

    other = json.loads(invoke("eval", run_id, "--formation", "rectangle-12", "--episodes", "3", "--checkpoint", "last",
                              "--registry", str(registry), "--json").stdout)
    assert (other["formation"], other["scenario"]) == ("rectangle-12", "tiny")  # the run's own scenario by default

    evals = Registry(registry).get(run_id).manifest["evals"]
    assert [e["episodes"] for e in evals] == [5, 3]
    assert all((registry / "runs" / run_id / e["path"]).is_file() for e in evals)


@pytest.mark.parametrize("algo", ["maddpg", "gat-maddpg"])
def test_other_algorithms_train_through_the_same_command_and_fly_any_n(tmp_path, algo):
    registry = tmp_path / "registry"
    algorithm = {k: v for k, v in TINY["algorithm"].items() if algo != "maddpg" or k not in ("gat_layers", "gat_heads")}
    payload = train_json(tmp_path, registry, "--algo", algo, "--steps", "96",
                         algorithm={**algorithm, "kind": "lde-maddpg"})
    assert payload["algo"] == algo and payload["frames"] == 96
    # maddpg's critic is fixed-N, its actor is not: a diamond-9 run flies 12 drones
    result = invoke("eval", payload["run_id"], "--formation", "rectangle-12", "--episodes", "2",
                    "--registry", str(registry), "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["formation"] == "rectangle-12"


def test_damaged_checkpoint_exits_4_and_unknown_run_exits_5(tmp_path):
    registry = tmp_path / "registry"
    payload = train_json(tmp_path, registry, "--steps", "64")
    run = Registry(registry).get(payload["run_id"])
    best = run.resolve_checkpoint("best")
    with h5py.File(best, "r") as f:  # bit rot inside the largest tensor's stored bytes
        tensors = []
        f.visititems(lambda _, o: tensors.append((o.size, o.id.get_offset())) if isinstance(o, h5py.Dataset) else None)
    size, offset = max(t for t in tensors if t[1] is not None)
    data = bytearray(best.read_bytes())
    data[offset + size // 2] ^= 0xFF
    best.write_bytes(bytes(data))
    damaged = invoke("eval", payload["run_id"], "--episodes", "2", "--registry", str(registry))
    assert damaged.exit_code == 4
    assert damaged.stderr.startswith("Error: ")

    missing = invoke("eval", "20200101T000000Z-abcdef", "--registry", str(registry))
    assert missing.exit_code == 5
    nowhere = invoke("eval", "no-such-run", "--registry", str(tmp_path / "empty"))
    assert nowhere.exit_code == 5
    assert invoke("runs", "show", "no-such-run", "--registry", str(registry)).exit_code == 5


def test_resume_refuses_spec_flags_and_rm_removes(tmp_path):
    registry = tmp_path / "registry"
    payload = train_json(tmp_path, registry, "--steps", "64")
    refused = invoke("train", "--resume", payload["run_id"], "--scenario", "s1", "--registry", str(registry))
    assert refused.exit_code == 2 and "--scenario" in refused.stderr
    resumed = json.loads(invoke("train", "--resume", payload["run_id"], "--steps", "96", "--registry", str(registry),
                                "--json").stdout)
    assert (resumed["run_id"], resumed["frames"]) == (payload["run_id"], 96)
    # the finished run's replay was removed: the extension says it refilled an empty buffer
    assert len(resumed["warnings"]) == 1 and "training.keep_replay" in resumed["warnings"][0]
    assert json.loads(invoke("runs", "rm", payload["run_id"], "--registry", str(registry), "--json").stdout)["removed"]
    assert json.loads(invoke("runs", "list", "--registry", str(registry), "--json").stdout)["runs"] == []


def test_sigterm_writes_a_checkpoint_marks_the_run_interrupted_and_exits_130(tmp_path):
    config = tiny_config(tmp_path, budget={"steps": 10**7})
    registry = tmp_path / "registry"
    command = [sys.executable, "-c", "from ldectl.cli.main import run; run()",
               "train", "--config", str(config), "--registry", str(registry), "--json"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(p.stat().st_size for p in registry.glob("runs/*/metrics.jsonl")):
        time.sleep(0.2)  # wait until it trains
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()[-500:]
    assert b"--resume" in err
    payload = json.loads(out)
    run = Registry(registry).get(payload["run_id"])
    assert payload["status"] == run.manifest["status"] == "interrupted"
    assert run.resolve_checkpoint("last").name == f"step_{payload['frames']}.h5"


def test_a_relative_scenario_path_is_read_beside_the_experiment_file(tmp_path, monkeypatch):
    """`train --config sub/exp.yaml` from another folder trains the scenario file next to exp.yaml."""
    sub = tmp_path / "project" / "sub"
    sub.mkdir(parents=True)
    scenario = {**TINY["scenario"], "name": "beside-the-config", "goal": [6.0, 7.0, 3.0]}
    (sub / "my-scenario.yaml").write_text(json.dumps(scenario))
    (sub / "exp.yaml").write_text(json.dumps({**TINY, "scenario": "my-scenario.yaml"}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "my-scenario.yaml").write_text(json.dumps({**scenario, "name": "the-wrong-one"}))
    monkeypatch.chdir(elsewhere)
    result = invoke("train", "--config", "../project/sub/exp.yaml", "--registry", str(tmp_path / "reg"), "--json")
    assert result.exit_code == 0, result.output
    run = Registry(tmp_path / "reg").get(json.loads(result.stdout)["run_id"])
    stored = run.spec_text()
    assert "beside-the-config" in stored and "the-wrong-one" not in stored
    assert "[6.0, 7.0, 3.0]" in stored
