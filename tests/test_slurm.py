"""`ldectl sweep run --executor slurm` against a real SLURM cluster (`scripts/slurm-local.sh up` starts one).

Skipped when no cluster is reachable, unless ``LDECTL_REQUIRE_SLURM=1`` (set
by ``.ci/run``, which starts the cluster first): then a missing cluster is a
failure. The test submits sweeps/smoke.yaml as one job array, sends SIGTERM
to one job while it trains (as a preemption would), and checks the job
checkpointed, was requeued, and finished; then that every cell is finished
and evaluated, from `sweep status`.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from test_tune import TINY_SPACE
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.store.registry import Registry
from ldectl.sweep.slurm import queue, slurm_available

SMOKE = Path(__file__).resolve().parents[1] / "sweeps" / "smoke.yaml"
REQUIRED = os.environ.get("LDECTL_REQUIRE_SLURM") == "1"

runner = CliRunner()


@pytest.fixture(scope="module")
def cluster() -> None:
    pytest.importorskip("submitit")
    if slurm_available():
        return
    if REQUIRED:
        pytest.fail("LDECTL_REQUIRE_SLURM=1 but no SLURM cluster answers (`scontrol ping`); start one with scripts/slurm-local.sh up")
    pytest.skip("no SLURM cluster reachable (sbatch missing or `scontrol ping` fails); start one with scripts/slurm-local.sh up")


def _manifests(registry: Path) -> list[dict]:
    out = []
    for path in registry.glob("runs/*/manifest.json"):
        try:
            out.append(json.loads(path.read_text()))
        except ValueError:
            continue
    return out


def _restarts(job: str) -> int:
    shown = subprocess.run(["scontrol", "show", "job", job], capture_output=True, text=True, timeout=30).stdout
    match = re.search(r"Restarts=(\d+)", shown)
    return int(match.group(1)) if match else 0


def test_slurm_array_requeues_a_terminated_job_and_finishes_every_cell(cluster, tmp_path):
    registry, logs = tmp_path / "registry", tmp_path / "logs"
    common = ["--registry", str(registry), "--logs", str(logs), "--json"]
    submitted = runner.invoke(app, ["sweep", "run", str(SMOKE), "--executor", "slurm", *common], catch_exceptions=False)
    assert submitted.exit_code == 0, submitted.output
    jobs = json.loads(submitted.stdout)["slurm_jobs"]
    assert len(jobs) == 6 and len(set(jobs.values())) == 6

    # one job, caught while it trains, gets SIGTERM: it must checkpoint and requeue itself
    victim = None
    deadline = time.monotonic() + 240
    while victim is None and time.monotonic() < deadline:
        for manifest in _manifests(registry):
            metrics = registry / "runs" / manifest["run_id"] / "metrics.jsonl"
            job = (manifest.get("worker") or {}).get("slurm_job")
            if manifest.get("status") == "running" and job and metrics.is_file() and metrics.stat().st_size:
                victim = manifest
                break
        time.sleep(0.05)
    assert victim is not None, "no job started training"
    job = victim["worker"]["slurm_job"]
    # scancel delivers the signal at once, but then keeps retrying while the job is in transition (requeueing):
    # it is stopped once the job is back in the queue, so the restarted job is not signalled again.
    scancel = subprocess.Popen(["scancel", "--signal=TERM", job])
    deadline = time.monotonic() + 120
    while _restarts(job) < 1 and time.monotonic() < deadline:
        time.sleep(0.5)
    if scancel.poll() is None:
        scancel.terminate()
    scancel.wait(timeout=30)
    assert _restarts(job) >= 1, f"job {job} was not requeued"
    assert Registry(registry).get(victim["run_id"]).manifest["status"] == "interrupted"  # stopped with a checkpoint
    # SLURM holds a requeued batch job for two minutes before it is eligible again; let it start now
    subprocess.run(["scontrol", "update", f"jobid={job}", "starttime=now"], check=True, timeout=30)

    deadline = time.monotonic() + 420
    while queue("smoke") and time.monotonic() < deadline:
        time.sleep(2)
    assert not queue("smoke"), f"jobs still queued: {queue('smoke')}"

    run = Registry(registry).get(victim["run_id"])
    manifest = run.manifest
    assert manifest["status"] == "finished" and manifest["frames"] == 480
    assert manifest["worker"]["slurm_job"] == job and manifest["worker"].get("slurm_restarts", 0) >= 1  # the same task, requeued
    log = "".join(p.read_text(errors="replace") for p in logs.glob(f"{job}_*log.err"))
    assert "checkpointed on signal 15; requeueing" in log

    status = runner.invoke(app, ["sweep", "status", str(SMOKE), *common], catch_exceptions=False)
    cells = json.loads(status.stdout)["cells"]
    assert len(cells) == 7
    assert all(c["state"] == "finished" and c["evals_done"] == c["evals_planned"] > 0 for c in cells), cells
    again = json.loads(runner.invoke(app, ["sweep", "run", str(SMOKE), "--executor", "slurm", *common]).stdout)
    assert again["slurm_jobs"] == {}  # nothing left to submit


TUNE_SPACE = {
    **TINY_SPACE,
    "name": "slurm-tiny",
    "space": {"algorithm.lr_actor": {"kind": "log_uniform", "low": 1e-4, "high": 1e-2}},
    "budget": {"trials": 3, "frames_per_trial": 160},
    "resources": {"cpus": 1, "mem_gb": 2.0, "time_min": 10},
}


def test_tune_workers_run_as_a_slurm_array_and_share_one_study(cluster, tmp_path):
    import yaml

    space = tmp_path / "space.yaml"
    space.write_text(yaml.safe_dump(TUNE_SPACE))
    registry, logs = tmp_path / "registry", tmp_path / "logs"
    common = ["--registry", str(registry), "--logs", str(logs), "--json"]
    result = runner.invoke(app, ["tune", str(space), "--executor", "slurm", "--jobs", "2", "--wait", *common],
                           catch_exceptions=False)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["study"] == "slurm-tiny-lde-maddpg" and len(payload["slurm_jobs"]) == 2
    trials = payload["status"]["trials"]
    assert [t["state"] for t in trials] == ["complete"] * 3  # the budget, shared by both workers, nothing run twice
    run_ids = {t["run_id"] for t in trials}
    assert len(run_ids) == 3
    listed = {m["run_id"]: m for m in _manifests(registry)}
    assert run_ids <= set(listed) and all(listed[r]["status"] == "finished" for r in run_ids)
    jobs = {t["worker"].get("slurm_job") for t in trials}
    assert jobs <= set(payload["slurm_jobs"]) and None not in jobs  # every trial ran in one of the array's jobs
