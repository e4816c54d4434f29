"""Fault injection: kill the process at each named fault point, fill the disk, make the registry read-only,
start two writers on one run, let a writer die; then check the registry.

The SQLite way: the code names its fault points (``ldectl.store.faults``)
and the environment variable ``LDECTL_FAULT`` breaks one of them in a child
process (see ``child_process``). After every fault: ``runs list`` lists every
run folder (readable runs, and the others under ``damaged``), the faulted run
evaluates or resumes (or the command exits 4 with one ``Error:`` line), a
resumed run ends bit for bit where an uninterrupted one does, and the other
runs of the registry keep every byte.

The real full disk (a small tmpfs) and read-only registry (a read-only bind
mount) need root and a private mount namespace; where those are missing the
simulated faults (``enospc``, ``erofs`` at a fault point) still run.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from child_process import run_cli, start_cli, wait_cli
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.faults import FAULT_ENV, FAULT_POINTS, NOTIFY_ENV
from ldectl.store.registry import Registry

pytestmark = pytest.mark.usefixtures("one_thread")

# 160 frames of 8 environments: held-out evaluations at frames 80 and 160, checkpoints at 80 (the first best)
# and 160 (the end), a replay segment with each; so "@2" below is the last checkpoint of the run.
TINY = {
    "scenario": {
        "name": "tiny", "goal": [8.0, 8.0, 3.0],
        "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]}, "episode": {"t_max": 2.0},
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


def cli(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def listing(registry: Path) -> dict:
    result = cli("runs", "list", "--registry", str(registry), "--json")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    return json.loads(result.stdout)


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` by relative path, with its SHA-256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def folders(registry: Path) -> set[str]:
    return {p.name for p in (registry / "runs").iterdir() if not p.name.startswith(".")}


def last_tensors(registry: Path, run_id: str) -> dict[str, torch.Tensor]:
    return load_checkpoint(Registry(registry).get(run_id).resolve_checkpoint("last")).tensors


def assert_same_tensors(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:  # networks, targets, Adam moments, RNG states, world tape: bit for bit
        assert torch.equal(a[key], b[key]), key


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A registry with two finished runs of TINY: ``bystander`` (never touched again) and ``target`` (evaluated,
    resumed); and the config file. Same spec and seed, so every run of TINY ends with the same tensors."""
    root = tmp_path_factory.mktemp("template")
    config = root / "tiny.yaml"
    config.write_text(json.dumps(TINY))  # JSON is YAML
    registry = root / "registry"
    ids = {}
    for name in ("bystander", "target"):
        result = cli("train", "--config", str(config), "--registry", str(registry), "--name", name, "--json")
        assert result.exit_code == 0, result.output
        ids[name] = json.loads(result.stdout)["run_id"]
    return registry, config, ids


@pytest.fixture
def world(template, tmp_path):
    """A fresh copy of the template registry, the config, the run ids and the bystander's bytes."""
    source, config, ids = template
    registry = tmp_path / "registry"
    shutil.copytree(source, registry)
    return registry, config, ids, snapshot(registry / "runs" / ids["bystander"])


def check_registry(registry: Path, ids: dict[str, str], bystander_bytes: dict[str, str]) -> dict:
    """What holds after any fault: every folder listed, the bystander listed as finished and unchanged."""
    listed = listing(registry)
    shown = {r["run_id"] for r in listed["runs"]} | {d["run_id"] for d in listed["damaged"]}
    assert shown == folders(registry)
    assert {r["run_id"]: r["status"] for r in listed["runs"]}[ids["bystander"]] == "finished"
    assert snapshot(registry / "runs" / ids["bystander"]) == bystander_bytes
    return listed


def test_every_fault_point_is_documented_and_reached():
    docs = (Path(__file__).parents[1] / "docs" / "robustness.md").read_text()
    for point in FAULT_POINTS:
        assert f"`{point}`" in docs, point
    source = "\n".join(p.read_text() for p in (Path(__file__).parents[1] / "ldectl").rglob("*.py"))
    for point in FAULT_POINTS:
        assert f'fault_point("{point}"' in source, point


# (point, hit, how the run lists after the kill, whether a checkpoint was recorded before it)
KILL_POINTS = [
    ("run.folder_created", 1, "damaged", False),
    ("run.created", 1, "created", False),
    ("manifest.updated", 1, "interrupted", False),  # the first update: status running
    ("checkpoint.temp_written", 2, "interrupted", True),
    ("checkpoint.renamed", 2, "interrupted", True),
    ("checkpoint.recorded", 2, "interrupted", True),
    ("replay.segment_sealed", 2, "interrupted", True),
]


@pytest.mark.parametrize(("point", "hit", "listed_as", "has_checkpoint"), KILL_POINTS, ids=[p[0] for p in KILL_POINTS])
def test_kill_at_a_fault_point_loses_nothing_finished(world, point, hit, listed_as, has_checkpoint):
    registry, config, ids, bystander = world
    killed = run_cli(["train", "--config", str(config), "--registry", str(registry), "--json"],
                     env={FAULT_ENV: f"{point}@{hit}=kill"})
    assert killed.signal == signal.SIGKILL, killed.stderr
    (run_id,) = folders(registry) - set(ids.values())

    listed = check_registry(registry, ids, bystander)
    if listed_as == "damaged":
        assert [d["run_id"] for d in listed["damaged"]] == [run_id]
        assert "no manifest" in listed["damaged"][0]["error"]
    else:
        status = {r["run_id"]: r["status"] for r in listed["runs"]}[run_id]
        assert status == listed_as

    evaluated = run_cli(["eval", run_id, "--episodes", "2", "--registry", str(registry), "--json"])
    if has_checkpoint:
        assert evaluated.code == 0, evaluated.stderr
    else:
        assert evaluated.code == 4
        evaluated.one_error_line()

    resumed = run_cli(["train", "--resume", run_id, "--registry", str(registry), "--json"])
    if listed_as == "damaged":  # nothing to resume: the folder goes with `runs rm`
        assert resumed.code == 4 and "runs rm" in resumed.one_error_line()
        assert cli("runs", "rm", run_id, "--registry", str(registry), "--json").exit_code == 0
        assert run_id not in folders(registry)
    else:
        assert resumed.code == 0, resumed.stderr
        assert (json.loads(resumed.stdout)["status"], json.loads(resumed.stdout)["frames"]) == ("finished", 160)
        assert_same_tensors(last_tensors(registry, run_id), last_tensors(registry, ids["bystander"]))
        assert not list((registry / "runs" / run_id).rglob("*.tmp"))
    check_registry(registry, ids, bystander)


def test_kill_after_the_eval_file_is_written(world):
    registry, _, ids, bystander = world
    target = registry / "runs" / ids["target"]
    killed = run_cli(["eval", ids["target"], "--episodes", "2", "--registry", str(registry)],
                     env={FAULT_ENV: "eval.written=kill"})
    assert killed.signal == signal.SIGKILL
    check_registry(registry, ids, bystander)
    (orphan,) = (target / "evals").iterdir()  # whole (renamed into place), only not listed
    assert orphan.suffix == ".h5" and Registry(registry).get(ids["target"]).manifest["evals"] == []

    again = run_cli(["eval", ids["target"], "--episodes", "2", "--registry", str(registry), "--json"])
    assert again.code == 0, again.stderr
    assert len(Registry(registry).get(ids["target"]).manifest["evals"]) == 1
    assert not list((target / "evals").glob("*.tmp")) and not list((target / "evals").glob(".*"))
    check_registry(registry, ids, bystander)


def test_a_failed_eval_record_leaves_no_file(world):
    registry, _, ids, bystander = world
    target = registry / "runs" / ids["target"]
    failed = run_cli(["eval", ids["target"], "--episodes", "2", "--registry", str(registry), "--json"],
                     env={FAULT_ENV: "eval.written=enospc"})
    assert failed.code == 4 and failed.stdout == ""
    assert "no space left" in failed.one_error_line()
    assert list((target / "evals").iterdir()) == []
    assert Registry(registry).get(ids["target"]).manifest["evals"] == []
    check_registry(registry, ids, bystander)


def test_a_training_that_fails_on_a_full_disk_keeps_its_last_checkpoint(world):
    """Simulated: the second checkpoint's write fails with ENOSPC."""
    registry, config, ids, bystander = world
    failed = run_cli(["train", "--config", str(config), "--registry", str(registry), "--json"],
                     env={FAULT_ENV: "checkpoint.temp_written@2=enospc"})
    assert failed.code == 4 and failed.stdout == ""
    line = failed.one_error_line()
    assert "no space left" in line and "keeps its checkpoint at frame 80" in line and "--resume" in line
    (run_id,) = folders(registry) - set(ids.values())
    run = Registry(registry).get(run_id)
    assert run.manifest["status"] == "interrupted" and run.manifest["step"] == 80  # nothing past 80 is claimed
    assert run.manifest["checkpoints"]["last"] == "checkpoints/step_80.h5"
    assert not list(run.dir.rglob("*.tmp"))
    check_registry(registry, ids, bystander)
    resumed = run_cli(["train", "--resume", run_id, "--registry", str(registry), "--json"])
    assert resumed.code == 0, resumed.stderr
    assert_same_tensors(last_tensors(registry, run_id), last_tensors(registry, ids["bystander"]))


def test_simulated_read_only_registry_is_exit_4(world):
    registry, config, ids, bystander = world
    refused = run_cli(["train", "--config", str(config), "--registry", str(registry)], env={FAULT_ENV: "run.created=erofs"})
    assert refused.code == 4
    assert "read-only" in refused.one_error_line()
    check_registry(registry, ids, bystander)


# -- one writer per run ---------------------------------------------------------------------------------


def _wait_for(path: Path, child: int, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert os.waitpid(child, os.WNOHANG) == (0, 0), "the child ended before reaching the fault point"
        assert time.monotonic() < deadline, "the child never reached the fault point"
        time.sleep(0.05)


def test_two_resumers_a_live_run_and_a_dead_writer(world, tmp_path):
    registry, _, ids, bystander = world
    target = ids["target"]
    notify = tmp_path / "stalled"
    resume = ["train", "--resume", target, "--steps", "240", "--registry", str(registry), "--json"]
    first = start_cli(resume, env={FAULT_ENV: "checkpoint.temp_written=stall", NOTIFY_ENV: str(notify)})
    try:
        _wait_for(notify, first[0])
        manifest_before = (registry / "runs" / target / "manifest.json").read_bytes()

        second = run_cli(resume)
        assert second.code == 4 and second.stdout == ""
        assert f"is being written by process {first[0]}" in second.one_error_line()
        removal = run_cli(["runs", "rm", target, "--registry", str(registry), "--yes"])
        assert removal.code == 4 and "is being written" in removal.one_error_line()
        assert (registry / "runs" / target / "manifest.json").read_bytes() == manifest_before  # not marked failed
        assert {r["run_id"]: r["status"] for r in listing(registry)["runs"]}[target] == "running"
    finally:
        os.kill(first[0], signal.SIGKILL)
        dead = wait_cli(*first)
    assert dead.signal == signal.SIGKILL

    rows = {r["run_id"]: r for r in listing(registry)["runs"]}
    assert rows[target]["status"] == "interrupted"  # the manifest still says running; its writer is gone
    shown = cli("runs", "show", target, "--registry", str(registry), "--json")
    assert json.loads(shown.stdout)["status"] == "interrupted"
    again = run_cli(resume)
    assert again.code == 0, again.stderr
    assert json.loads(again.stdout)["frames"] == 240
    assert not list((registry / "runs" / target).rglob("*.tmp"))
    check_registry(registry, ids, bystander)


def test_a_second_ctrl_c_during_the_checkpoint_stops_at_once(world, tmp_path):
    registry, config, ids, bystander = world
    long_config = tmp_path / "long.yaml"
    long_config.write_text(json.dumps({**TINY, "budget": {"steps": 10**7}, "training": {**TINY["training"],
                                                                                        "eval_every": 10**9}}))
    notify = tmp_path / "stalled"
    child = start_cli(["train", "--config", str(long_config), "--registry", str(registry), "--json"],
                      env={FAULT_ENV: "checkpoint.temp_written=stall", NOTIFY_ENV: str(notify)})
    try:
        deadline = time.monotonic() + 300
        while not any(p.stat().st_size for p in registry.glob("runs/*/metrics.jsonl") if p.parent.name not in ids.values()):
            assert time.monotonic() < deadline and os.waitpid(child[0], os.WNOHANG) == (0, 0)
            time.sleep(0.05)  # until the new run trains (its signal handler is in place)
        os.kill(child[0], signal.SIGINT)  # first: finish the iteration, write a checkpoint
        _wait_for(notify, child[0])  # ... which stalls half-written
        os.kill(child[0], signal.SIGINT)  # second: stop now
    finally:
        outcome = wait_cli(*child)
    assert outcome.code == 130 and outcome.stdout == ""
    assert outcome.one_error_line().startswith("Error: interrupted again")
    (run_id,) = folders(registry) - set(ids.values())
    assert list((registry / "runs" / run_id / "checkpoints").glob("*.tmp"))  # the half-written checkpoint
    assert {r["run_id"]: r["status"] for r in listing(registry)["runs"]}[run_id] == "interrupted"
    resumed = run_cli(["train", "--resume", run_id, "--steps", "64", "--registry", str(registry), "--json"])
    assert resumed.code == 0, resumed.stderr
    assert not list((registry / "runs" / run_id).rglob("*.tmp"))
    check_registry(registry, ids, bystander)


# -- real disks: a full tmpfs, a read-only bind mount ------------------------------------------------------

_CLONE_NEWNS = 0x00020000


def _in_private_mounts(task, result_file: Path, timeout: float = 600.0) -> dict:
    """Run ``task()`` (which returns a JSON-able dict) in a forked child with its own mount namespace, so
    the mounts it makes vanish with it and no other process sees them."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.unshare(_CLONE_NEWNS) != 0:
                raise OSError(ctypes.get_errno(), "unshare")
            subprocess.run(["mount", "--make-rprivate", "/"], check=True, capture_output=True)
            result_file.write_text(json.dumps(task()))
            code = 0
        except BaseException as exc:
            result_file.write_text(json.dumps({"unavailable": f"{type(exc).__name__}: {exc}"}))
        finally:
            os._exit(code)
    deadline = time.monotonic() + timeout
    while os.waitpid(pid, os.WNOHANG) == (0, 0):
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            pytest.fail("the mount-namespace child hung")
        time.sleep(0.05)
    return json.loads(result_file.read_text())


def _mount(*args: str) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True)


@pytest.fixture(scope="module")
def private_mounts(tmp_path_factory):
    """Skip unless this process may mount a tmpfs in a private mount namespace (root on Linux)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) for a real tmpfs; the simulated disk faults above still ran")
    probe = tmp_path_factory.mktemp("probe")

    def try_tmpfs() -> dict:
        _mount("-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe))
        return {"ok": True}

    outcome = _in_private_mounts(try_tmpfs, probe.parent / "probe.json", timeout=60)
    if "unavailable" in outcome:
        pytest.skip(f"cannot mount a tmpfs in a private namespace ({outcome['unavailable']})")


def _summary(outcome) -> dict:
    return {"code": outcome.code, "signal": outcome.signal, "stdout": outcome.stdout, "stderr": outcome.stderr}


@pytest.mark.usefixtures("private_mounts")
def test_a_real_full_disk_keeps_the_last_checkpoint(template, tmp_path):
    source, config, ids = template
    disk = tmp_path / "small-disk"
    disk.mkdir()

    def scenario() -> dict:
        _mount("-t", "tmpfs", "-o", "size=16m", "tmpfs", str(disk))
        registry = disk / "registry"
        shutil.copytree(source, registry)
        bystander = snapshot(registry / "runs" / ids["bystander"])
        # after the first checkpoint is recorded, fill the disk for real: the run then meets ENOSPC wherever it writes
        train = run_cli(["train", "--config", str(config), "--registry", str(registry), "--json"],
                        env={FAULT_ENV: "checkpoint.recorded=fill"})
        (run_id,) = folders(registry) - set(ids.values())
        full_list = run_cli(["runs", "list", "--registry", str(registry), "--json"])
        full_eval = run_cli(["eval", ids["target"], "--episodes", "2", "--registry", str(registry), "--json"])
        for filler in registry.rglob(".fault-fill"):
            filler.unlink()
        evals_left = sorted(p.name for p in (registry / "runs" / ids["target"] / "evals").iterdir())
        resumed = run_cli(["train", "--resume", run_id, "--registry", str(registry), "--json"])
        resumed_tensors, whole_tensors = last_tensors(registry, run_id), last_tensors(registry, ids["bystander"])
        same = resumed_tensors.keys() == whole_tensors.keys() and all(
            torch.equal(resumed_tensors[k], whole_tensors[k]) for k in whole_tensors)
        check_registry(registry, ids, bystander)
        return {"train": _summary(train), "list": _summary(full_list), "eval": _summary(full_eval),
                "evals_left": evals_left, "resumed": _summary(resumed), "same_tensors": same,
                "tmp_left": [str(p) for p in registry.rglob("*.tmp")]}

    result = _in_private_mounts(scenario, tmp_path / "result.json")
    assert "unavailable" not in result, result
    train = result["train"]
    assert train["code"] == 4 and train["stdout"] == "", train
    (line,) = train["stderr"].splitlines()
    assert line.startswith("Error: cannot ") and "no space left" in line and "keeps its checkpoint at frame 80" in line
    assert result["list"]["code"] == 0 and result["list"]["stderr"] == ""
    assert json.loads(result["list"]["stdout"])["damaged"] == []
    assert result["eval"]["code"] == 4 and "no space left" in result["eval"]["stderr"]
    assert result["evals_left"] == []  # no empty or partial evaluation file
    assert result["resumed"]["code"] == 0, result["resumed"]
    assert result["same_tensors"] and result["tmp_left"] == []


@pytest.mark.usefixtures("private_mounts")
def test_a_real_read_only_registry_is_exit_4_everywhere(template, tmp_path):
    source, config, ids = template
    registry = tmp_path / "registry"
    shutil.copytree(source, registry)
    before = snapshot(registry)
    target = ids["target"]
    commands = {
        "train": ["train", "--config", str(config), "--registry", str(registry)],
        "resume": ["train", "--resume", target, "--steps", "240", "--registry", str(registry)],
        "eval": ["eval", target, "--episodes", "2", "--registry", str(registry)],
        "rm": ["runs", "rm", target, "--registry", str(registry), "--yes"],
        "reindex": ["runs", "reindex", "--registry", str(registry)],
        "list": ["runs", "list", "--registry", str(registry), "--json"],
        "show": ["runs", "show", target, "--registry", str(registry), "--json"],
        "eval_checkpoint": ["eval", target, "--episodes", "2", "--checkpoint", "step_80", "--registry", str(registry)],
    }

    def scenario() -> dict:
        _mount("--bind", str(registry), str(registry))
        _mount("-o", "remount,bind,ro", str(registry))
        try:
            (registry / "probe").write_text("x")
            return {"unavailable": "the bind mount is writable"}
        except OSError as exc:
            assert exc.errno == errno.EROFS
        return {name: _summary(run_cli(args)) for name, args in commands.items()}

    result = _in_private_mounts(scenario, tmp_path / "result.json")
    assert "unavailable" not in result, result
    for name in ("train", "resume", "eval", "rm", "reindex", "eval_checkpoint"):
        outcome = result[name]
        assert outcome["code"] == 4, (name, outcome)
        (line,) = outcome["stderr"].splitlines()
        assert line.startswith("Error: ") and ("read-only" in line or "readonly" in line), (name, line)
    for name in ("list", "show"):
        assert result[name]["code"] == 0 and result[name]["stderr"] == "", (name, result[name])
    assert {r["run_id"] for r in json.loads(result["list"]["stdout"])["runs"]} == set(ids.values())
    assert snapshot(registry) == before
