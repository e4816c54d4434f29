"""Sweeps: the spec, its expansion into cells, and `ldectl sweep run|status` with the local executor.

The runs train the tiny inline task of sweeps/smoke.yaml for a few hundred
frames: these tests check the plumbing (labels, one run per cell, skip,
resume, evaluations stored once, states), not learning.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.errors import SpecError
from ldectl.specs.cells import load_sweep
from ldectl.specs.sweep import ResourcesSpec
from ldectl.store.registry import LABEL_RE, Registry
from ldectl.sweep.jobs import jobs_for, lock_held, run_job, worker_lock
from ldectl.sweep.state import cell_states

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "smoke.yaml"
PAPER = ROOT / "sweeps" / "paper.yaml"

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def smoke_data() -> dict:
    return yaml.safe_load(SMOKE.read_text())


def write_sweep(folder: Path, data: dict, name: str = "sweep.yaml") -> Path:
    path = folder / name
    path.write_text(json.dumps(data))  # JSON is YAML
    return path


def comparison_only(folder: Path, seeds: list[int]) -> Path:
    """The smoke sweep's comparison grid alone (lde-maddpg and maddpg × ``seeds``), own-scenario evaluation only."""
    data = smoke_data()
    grid = data["grids"]["comparison"]
    grid["axes"]["seed"] = seeds
    grid["evaluate"] = [{"episodes": 4}]
    data["grids"] = {"comparison": grid}
    return write_sweep(folder, data)


def test_schema_and_validate_know_sweep_files(tmp_path):
    schema = json.loads(invoke("spec", "schema", "sweep", "--json").stdout)["schema"]
    assert {"base", "grids", "resources", "references"} <= set(schema["properties"])
    result = invoke("validate", str(SMOKE), str(PAPER), "--json")
    assert result.exit_code == 0, result.output
    assert [f["kind"] for f in json.loads(result.stdout)["files"]] == ["sweep", "sweep"]


@pytest.mark.parametrize(
    ("change", "where", "message"),
    [
        ({"axes": {"algorithm": ["lde-maddpg", "no-such-learner"]}}, "grids.g.axes.algorithm.1", "unknown learner 'no-such-learner'"),
        ({"axes": {"set": {"algorithm.no_such_field": [1]}}}, "algorithm.no_such_field", "unknown field"),
        ({"axes": {"seed": [0]}, "exclude": [{"colour": "red"}]}, "grids.g.exclude.0.colour", "not an axis of this grid"),
        ({"evaluate": [{"random": 5, "scenario": "s1"}]}, "grids.g.evaluate.0.random", "leave `scenario` out"),
        ({"evaluate": [{"formation": "no-such-formation"}]}, "grids.g.evaluate.0.formation", "not a shipped name"),
    ],
)
def test_invalid_sweeps_exit_3_naming_the_field(tmp_path, change, where, message):
    data = smoke_data()
    data["grids"] = {"g": change}
    result = invoke("validate", str(write_sweep(tmp_path, data)))
    assert result.exit_code == 3
    assert where in result.stderr and message in result.stderr, result.stderr


def test_grid_with_exclude_include_and_dotted_fields_gives_stable_readable_labels(tmp_path):
    data = smoke_data()
    data["grids"] = {"g": {
        "axes": {"algorithm": ["lde-maddpg", "maddpg"], "seed": [0, 1], "set": {"algorithm.batch_size": [16, 32]}},
        "exclude": [{"algorithm": "maddpg", "algorithm.batch_size": 32}],
        "include": [{"algorithm": "gat-maddpg", "seed": 5}],
    }}
    path = write_sweep(tmp_path, data)
    cells = load_sweep(path).cells
    assert len(cells) == 2 * 2 * 2 - 2 + 1
    assert [c.label for c in load_sweep(path).cells] == [c.label for c in cells]  # deterministic
    assert len({c.label for c in cells}) == len(cells) and all(LABEL_RE.match(c.label) for c in cells)
    first = cells[0]
    assert first.label.startswith("smoke.g.lde-maddpg.seed0.batch_size16.")
    assert (first.spec.algorithm.batch_size, first.spec.seed, first.spec.name) == (16, 0, first.label)
    assert not any(c.algo == "maddpg" and c.spec.algorithm.batch_size == 32 for c in cells)
    extra = cells[-1]
    assert (extra.algo, extra.seed, extra.values) == ("gat-maddpg", 5, {"algorithm": "gat-maddpg", "seed": 5})
    # a learner switch keeps the base's shared hyperparameters, as `train --algo` does
    assert extra.spec.algorithm.embed_dim == 16 and extra.spec.algorithm.beta == 0.0


def test_evaluation_plan_reward_axis_and_shared_runs():
    sweep = load_sweep(SMOKE)
    by_grid = {c.grid: c for c in sweep.cells}
    assert [e.key() for e in by_grid["comparison"].evals] == ["tiny/diamond-9/8@0/best", "random/diamond-9/4@0/best"]
    assert [e.formation for e in by_grid["generalisation"].evals] == ["diamond-9", "rectangle-12", "grid-25", "grid-40"]
    rewards = {c.values["reward"]: c.spec.scenario.reward.enabled_terms() for c in sweep.cells if c.grid == "ablation"}
    assert rewards == {"A": ("global", "collision", "obstacle", "boundary", "arrival"), "E": ("global",)}
    # preset A with seed 0 is the comparison's lde-maddpg seed 0: one run, both cells' evaluations
    jobs = jobs_for(sweep.cells, sweep.name, "registry", threads=1)
    assert len(sweep.cells) == 7 and len(jobs) == 6
    shared = next(j for j in jobs if len(j.cells) == 2)
    assert shared.cells[1].startswith("smoke.ablation.A.") and len(shared.evals) == 2


def test_paper_sweep_names_the_comparison_ablation_and_generalisation():
    sweep = load_sweep(PAPER)
    roles = {c.role for c in sweep.cells}
    assert roles == {"comparison", "ablation", "generalisation"}
    comparison = [c for c in sweep.cells if c.role == "comparison"]
    assert {c.scenario for c in comparison} == {f"s{i}" for i in range(1, 9)}
    assert {c.seed for c in comparison} == {0, 1, 2}
    assert {c.spec.scenario.reward.preset for c in sweep.cells if c.role == "ablation"} == set("ABCDE")
    general = [e.formation for c in sweep.cells if c.role == "generalisation" for e in c.evals]
    assert {"grid-40", "grid-25"} <= set(general)


def test_resources_parse_extra_sbatch_lines():
    resources = ResourcesSpec(sbatch=["--qos=normal", "--exclusive"])
    assert resources.sbatch_parameters() == {"qos": "normal", "exclusive": True}
    with pytest.raises(ValueError, match="not `--key=value`"):
        ResourcesSpec(sbatch=["qos normal"])


def test_dry_run_lists_cells_and_prints_the_job_script(tmp_path):
    pytest.importorskip("submitit")
    result = invoke("sweep", "run", str(SMOKE), "--registry", str(tmp_path / "reg"), "--executor", "slurm", "--dry-run",
                    "--logs", str(tmp_path / "logs"), "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert len(payload["cells"]) == 7 and len(payload["jobs"]) == 6
    assert {c["action"] for c in payload["cells"]} == {"start"}
    assert "#SBATCH --array=0-5" in payload["script"] and "#SBATCH --cpus-per-task=1" in payload["script"]
    assert "#SBATCH --signal=USR2@120" in payload["script"]
    assert not (tmp_path / "reg").exists()  # a dry run writes nothing


def _manifests(registry: Path) -> list[dict]:
    out = []
    for path in registry.glob("runs/*/manifest.json"):
        try:
            out.append(json.loads(path.read_text()))
        except ValueError:
            continue  # being replaced
    return out


def test_local_sweep_resumes_only_a_killed_cell_then_starts_nothing(tmp_path):
    """Two workers share one registry; one is killed mid-run; the next call resumes only it; the one after starts nothing."""
    path = comparison_only(tmp_path, seeds=[0, 1])
    registry = tmp_path / "registry"
    command = [sys.executable, "-m", "ldectl.cli.main", "sweep", "run", str(path), "--registry", str(registry),
               "--jobs", "2", "--json"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    victim = None
    deadline = time.monotonic() + 180
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        for manifest in _manifests(registry):
            metrics = registry / "runs" / manifest["run_id"] / "metrics.jsonl"
            if manifest.get("status") == "running" and metrics.is_file() and metrics.stat().st_size and manifest.get("worker"):
                victim = manifest
                break
        time.sleep(0.05)
    assert victim is not None, "no cell started training"
    os.kill(victim["worker"]["pid"], signal.SIGKILL)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err.decode()[-800:]
    assert b"cells were interrupted" in err
    first = json.loads(out)
    states = {c["label"]: c["state"] for c in first["final"]}
    assert states.pop(victim["name"]) == "interrupted"
    assert set(states.values()) == {"finished"}

    second = json.loads(invoke("sweep", "run", str(path), "--registry", str(registry), "--json").stdout)
    assert (second["started"], second["resumed"]) == ([], [victim["name"]])
    assert {c["state"] for c in second["final"]} == {"finished"}
    run = Registry(registry).get(victim["run_id"])
    assert run.manifest["frames"] == 480 and len(run.manifest["evals"]) == 1

    third = json.loads(invoke("sweep", "run", str(path), "--registry", str(registry), "--json").stdout)
    assert third["jobs"] == [] and third["started"] == [] and third["resumed"] == []
    status = json.loads(invoke("sweep", "status", str(path), "--registry", str(registry), "--json").stdout)
    assert status["counts"]["finished"] == 4 and len(_manifests(registry)) == 4  # one run per cell, none duplicated


def test_a_held_run_is_running_and_a_failing_evaluation_is_failed_with_its_error(tmp_path, monkeypatch):
    path = comparison_only(tmp_path, seeds=[0])
    sweep = load_sweep(path)
    registry = Registry(tmp_path / "registry")
    job = jobs_for(sweep.cells, sweep.name, registry.root, threads=1)[0]

    import ldectl.sweep.jobs as jobs_module

    def broken(run, planned, root):
        raise SpecError("scenario 'gone'", "evaluate", "the file was removed")

    monkeypatch.setattr(jobs_module, "fly", broken)
    outcome = run_job(job)
    assert (outcome.outcome, outcome.trained, outcome.error) == ("failed", "started", "scenario 'gone': evaluate: the file was removed")
    states = {s.label: s for s in cell_states(sweep.cells, sweep.name, registry)}
    failed = states[job.label]
    assert (failed.state, failed.error, failed.frames) == ("failed", outcome.error, 480)
    assert states[sweep.cells[1].label].state == "pending"

    run = registry.get(failed.run_id)
    with worker_lock(run.dir) as held:
        assert held and lock_held(run.dir)
        assert run_job(job).outcome == "busy"
        assert cell_states(sweep.cells, sweep.name, registry)[0].state == "running"
    assert not lock_held(run.dir)
    monkeypatch.undo()
    retried = run_job(job)  # trained already: only the evaluation is flown
    assert (retried.outcome, retried.trained, len(retried.evaluated)) == ("finished", None, 1)
    assert cell_states(sweep.cells, sweep.name, registry)[0].state == "finished"
