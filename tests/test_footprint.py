"""Run folders a sweep can afford: disk use, garbage collection, and metrics.h5 beside metrics.jsonl.

The garbage-collection tests lay out run folders by hand (files of known
sizes, manifests pointing at them), so every byte counted and every file
removed is known in advance; no training runs here.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.specs.experiment import TrainingSpec
from ldectl.store.footprint import collect_garbage, plan_gc, registry_usage, run_usage
from ldectl.store.metrics_h5 import FORMAT_NAME, read_columns, read_records, rebuild_metrics_h5
from ldectl.store.metrics_log import effective_records
from ldectl.store.registry import Registry

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def write(path: Path, size: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    return path


def make_run(registry: Registry, *, status: str, last: int | None, best: int | None = None, keep_replay: bool = False,
             keep_checkpoints: int = 2, name: str | None = None):
    spec_text = f"seed: 0\ntraining:\n  keep_checkpoints: {keep_checkpoints}\n  keep_replay: {str(keep_replay).lower()}\n"
    run = registry.new_run(spec_text=spec_text, name=name, algo="lde-maddpg", scenario="s7", formation="diamond-9", seed=0)
    pointers = {"last": f"checkpoints/step_{last}.h5" if last is not None else None,
                "best": f"checkpoints/step_{best}.h5" if best is not None else None}
    run.update_manifest(status=status, checkpoints=pointers)
    return run


def files_of(root: Path) -> dict[str, int]:
    return {p.relative_to(root).as_posix(): p.stat().st_size for p in root.rglob("*") if p.is_file()}


# -- disk use -------------------------------------------------------------------


def test_disk_use_counts_every_part_of_a_run_folder(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, status="finished", last=300)
    base = run_usage(run.dir)  # manifest, spec and lock so far: "other"
    assert base["replay"] == base["checkpoints"] == base["evals"] == base["metrics"] == 0 and base["other"] > 0
    write(run.dir / "replay" / "seg_0.h5", 1000)
    write(run.dir / "replay" / "seg_100.h5", 500)
    write(run.dir / "checkpoints" / "step_300.h5", 300)
    write(run.dir / "evals" / "e.h5", 70)
    write(run.dir / "metrics.jsonl", 11)
    write(run.dir / "metrics.h5", 4)
    write(run.dir / "stray.txt", 9)
    usage = run_usage(run.dir)
    assert (usage["replay"], usage["checkpoints"], usage["evals"], usage["metrics"]) == (1500, 300, 70, 15)
    assert usage["other"] == base["other"] + 9
    assert usage["total"] == 1500 + 300 + 70 + 15 + base["other"] + 9

    other = make_run(registry, status="interrupted", last=None)
    whole = registry_usage(registry)
    assert [r["run_id"] for r in whole["runs"]] == [run.id, other.id]
    assert whole["runs_total"]["total"] == usage["total"] + run_usage(other.dir)["total"]
    assert whole["registry_bytes"] > whole["runs_total"]["total"]  # FORMAT and the index besides the runs

    shown = json.loads(invoke("runs", "du", run.id, "--registry", str(registry.root), "--json").stdout)
    assert shown["schema_version"] == 1 and [r["bytes"] for r in shown["runs"]] == [usage]
    listed = json.loads(invoke("runs", "list", "--registry", str(registry.root), "--json").stdout)
    assert {r["run_id"]: r["size_bytes"] for r in listed["runs"]} == {run.id: usage["total"],
                                                                    other.id: run_usage(other.dir)["total"]}
    table = invoke("runs", "du", "--registry", str(registry.root))
    assert table.exit_code == 0 and run.id in table.stdout
    assert f"registry folder: {whole['registry_bytes'] / 1000:.1f} kB" in table.stdout


# -- garbage collection -----------------------------------------------------------


@pytest.fixture
def littered(tmp_path):
    """Five runs and what a collection may take from each (paths relative to the run folder)."""
    registry = Registry(tmp_path / "reg").open()
    finished = make_run(registry, status="finished", last=400, best=100, name="finished")
    for step in (100, 200, 300, 400):
        write(finished.dir / "checkpoints" / f"step_{step}.h5", 1000 + step)
    write(finished.dir / "replay" / "seg_0.h5", 5000)
    write(finished.dir / "replay" / "seg_250.h5", 3000)
    write(finished.dir / "checkpoints" / "step_500.h5.tmp", 7)

    kept = make_run(registry, status="finished", last=200, keep_replay=True, name="kept")
    write(kept.dir / "checkpoints" / "step_200.h5", 1200)
    write(kept.dir / "replay" / "seg_0.h5", 4000)

    interrupted = make_run(registry, status="interrupted", last=300, best=300, name="interrupted")
    write(interrupted.dir / "checkpoints" / "step_300.h5", 1300)
    write(interrupted.dir / "checkpoints" / "step_400.h5", 1400)  # saved, never recorded
    write(interrupted.dir / "replay" / "seg_0.h5", 2000)
    write(interrupted.dir / "replay" / "seg_200.h5", 1000)
    write(interrupted.dir / "replay" / "seg_300.h5", 900)  # written after the last checkpoint
    write(interrupted.dir / "replay" / "seg_400.h5.tmp", 11)

    running = make_run(registry, status="running", last=100, name="running")
    for step in (10, 50, 100):
        write(running.dir / "checkpoints" / f"step_{step}.h5", step)
    write(running.dir / "replay" / "seg_0.h5", 6000)

    locked = make_run(registry, status="finished", last=100, name="locked")
    write(locked.dir / "checkpoints" / "step_100.h5", 100)
    write(locked.dir / "replay" / "seg_0.h5", 6000)

    expected = {
        (finished.id, "replay/seg_0.h5", "replay"), (finished.id, "replay/seg_250.h5", "replay"),
        (finished.id, "checkpoints/step_200.h5", "checkpoint"),  # not among the newest 2 (300, 400), not best (100)
        (finished.id, "checkpoints/step_500.h5.tmp", "stray"),
        (interrupted.id, "checkpoints/step_400.h5", "stray"),
        (interrupted.id, "replay/seg_300.h5", "stray"), (interrupted.id, "replay/seg_400.h5.tmp", "stray"),
    }
    writer = _hold_lock(running.dir / ".writer.lock", "flock")  # the running run's trainer is alive
    yield registry, {"finished": finished, "kept": kept, "interrupted": interrupted, "running": running,
                     "locked": locked}, expected
    writer.kill()
    writer.wait()


def _hold_lock(path: Path, how: str = "lockf") -> subprocess.Popen:
    """Another process holding a POSIX record lock (``lockf``) or a whole-file lock (``flock``) on ``path`` until killed."""
    code = (f"import fcntl, sys, time; f = open(sys.argv[1], 'a'); fcntl.{how}(f, fcntl.LOCK_EX); "
            "print('held', flush=True); time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
    return proc


def test_gc_dry_run_lists_and_gc_removes_exactly_what_it_listed(littered):
    registry, runs, expected = littered
    holder = _hold_lock(runs["locked"].dir / ".manifest.lock")
    try:
        before = files_of(registry.root)
        dry = invoke("runs", "gc", "--dry-run", "--registry", str(registry.root), "--json")
        assert dry.exit_code == 0, dry.output
        listed = json.loads(dry.stdout)
        assert listed["dry_run"] is True
        assert {(r["run_id"], r["path"], r["kind"]) for r in listed["removals"]} == expected
        assert files_of(registry.root) == before  # a dry run removes nothing
        skipped = {s["run_id"]: s["reason"] for s in listed["skipped"]}
        assert set(skipped) == {runs["running"].id, runs["locked"].id}
        assert "running" in skipped[runs["running"].id] and ".manifest.lock" in skipped[runs["locked"].id]
        assert listed["bytes"] == sum(r["bytes"] for r in listed["removals"]) == 5000 + 3000 + 1200 + 7 + 1400 + 900 + 11

        done = json.loads(invoke("runs", "gc", "--registry", str(registry.root), "--json").stdout)
    finally:
        holder.kill()
        holder.wait()
    assert done["removals"] == listed["removals"]
    after = files_of(registry.root)
    gone = {f"runs/{r['run_id']}/{r['path']}" for r in listed["removals"]}
    assert set(before) - set(after) == gone
    changed = {path for path in after if path in before and after[path] != before[path]}
    assert {Path(p).name for p in changed} <= {"manifest.json", "index.sqlite", "index.sqlite-wal", "index.sqlite-shm"}

    finished = registry.get(runs["finished"].id).manifest
    assert finished["replay_removed"] == {"frames": 400, "by": "gc", "bytes": 8000}
    assert not (runs["finished"].dir / "replay").exists()
    assert "replay_removed" not in registry.get(runs["interrupted"].id).manifest  # its stray files only
    # now that the lock is free a second collection finds the locked run's replay only,
    # and `--kept-replay` takes the kept run's replay too
    again = json.loads(invoke("runs", "gc", "--registry", str(registry.root), "--json").stdout)["removals"]
    assert [(r["run_id"], r["path"]) for r in again] == [(runs["locked"].id, "replay/seg_0.h5")]
    kept = plan_gc(registry, kept_replay=True).removals
    assert [(r.run_id, r.path) for r in kept] == [(runs["kept"].id, "replay/seg_0.h5")]


def test_gc_leaves_a_run_that_started_training_after_the_dry_run(littered):
    registry, runs, _ = littered
    plan = plan_gc(registry)
    resumer = _hold_lock(runs["interrupted"].dir / ".writer.lock", "flock")  # resumed meanwhile
    registry.get(runs["interrupted"].id).update_manifest(status="running")
    from ldectl.store.footprint import apply_gc

    try:
        done = apply_gc(registry, plan)
    finally:
        resumer.kill()
        resumer.wait()
    assert {r.run_id for r in done.removals} == {runs["finished"].id, runs["locked"].id}  # nobody holds its lock here
    assert (runs["interrupted"].dir / "replay" / "seg_300.h5").is_file()
    assert [s["run_id"] for s in done.skipped] == [runs["interrupted"].id]


def test_gc_keep_checkpoints_overrides_the_runs_own_and_text_output(littered):
    registry, runs, _ = littered
    result = collect_garbage(registry, dry_run=True, keep_checkpoints=1)
    pruned = {r.path for r in result.removals if r.run_id == runs["finished"].id and r.kind == "checkpoint"}
    assert pruned == {"checkpoints/step_200.h5", "checkpoints/step_300.h5"}  # 400 is last, 100 is best
    text = invoke("runs", "gc", "--dry-run", "--registry", str(registry.root))
    assert text.exit_code == 0 and "would remove 8 files" in text.stdout  # the 7 of the fixture, the locked run's replay
    bad = invoke("runs", "gc", "--keep-checkpoints", "0", "--registry", str(registry.root))
    assert bad.exit_code == 2


# -- metrics.h5 -------------------------------------------------------------------


LOG = [
    {"kind": "train", "frames": 64, "episodes": 8, "swarm_reward": -12.5, "noise_std": None, "wall_s": 1.0},
    {"kind": "update", "frames": 100, "episodes": 8, "updates": 5, "actor_loss": 0.25, "wall_s": 1.5},
    {"kind": "eval", "frames": 128, "episodes": 8, "score": 0.5, "best": True, "completion_rate": 0.75, "wall_s": 2.0},
    {"kind": "train", "frames": 192, "episodes": 16, "swarm_reward": -3.0, "noise_std": 0.2, "wall_s": 3.0},  # lost
    {"kind": "resume", "frames": 128},
    {"kind": "train", "frames": 192, "episodes": 16, "swarm_reward": -4.0, "noise_std": 0.2, "wall_s": 3.1},
    {"kind": "eval", "frames": 256, "episodes": 24, "score": 0.25, "best": False, "completion_rate": None, "wall_s": 4.0},
]


def test_resume_markers_drop_the_records_of_the_crashed_session():
    kept = effective_records(LOG)
    assert [(r["kind"], r["frames"]) for r in kept] == [
        ("train", 64), ("update", 100), ("eval", 128), ("resume", 128), ("train", 192), ("eval", 256)]
    assert kept[4]["swarm_reward"] == -4.0


def test_metrics_h5_matches_the_log_field_for_field(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, status="finished", last=None)
    for record in LOG:
        run.append_metrics(record)
    path = rebuild_metrics_h5(run)
    kept = effective_records(LOG)
    with h5py.File(path, "r") as f:  # as a user reads it, with h5py alone
        assert (f.attrs["format"], f.attrs["format_version"], f.attrs["run_id"]) == (FORMAT_NAME, "1.0", run.id)
        assert f.attrs["records"] == len(kept) and f.attrs["source_bytes"] == run.metrics_path.stat().st_size
        assert sorted(f) == ["eval", "resume", "train", "update"]
        assert list(f["train/frames"][()]) == [64, 192] and f["train/frames"].dtype.kind == "i"
        assert list(f["eval/best"][()]) == [True, False] and f["eval/best"].dtype == bool
        assert math.isnan(f["train/noise_std"][0]) and f["train/noise_std"][1] == 0.2
        assert math.isnan(f["eval/completion_rate"][1])
    columns = read_columns(path)
    for position, record in enumerate(kept):
        group = columns[record["kind"]]
        row = list(group["_order"]).index(position)
        for key, value in record.items():
            if key == "kind":
                continue
            stored = group[key][row]
            assert (math.isnan(stored) if value is None else stored == value), (record, key)
    assert read_records(path) == kept  # and back to the records, in log order


_KILL_DURING_THE_REWRITE = """
import os, signal, sys
import h5py
from ldectl.store.metrics_h5 import rebuild_metrics_h5
from ldectl.store.registry import Registry

run = Registry(sys.argv[1]).get(sys.argv[2])
real_create = h5py.Group.create_dataset

def create_then_die(self, name, *args, **kwargs):
    if self.name == "/eval":  # the train group is written, the eval group half
        os.kill(os.getpid(), signal.SIGKILL)
    return real_create(self, name, *args, **kwargs)

h5py.Group.create_dataset = create_then_die
rebuild_metrics_h5(run)
"""


def test_metrics_h5_survives_a_kill_during_its_rewrite(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, status="interrupted", last=None)
    for record in LOG[:3]:
        run.append_metrics(record)
    path = rebuild_metrics_h5(run)
    before = read_records(path)
    for record in LOG[3:]:
        run.append_metrics(record)
    killed = subprocess.run([sys.executable, "-c", _KILL_DURING_THE_REWRITE, str(registry.root), run.id],
                            capture_output=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-500:]
    assert read_records(path) == before == LOG[:3]  # the previous file, whole
    assert len(list(run.dir.glob(".metrics.h5.*.tmp"))) == 1  # the cut-short rewrite

    # `runs reindex` sees the file is stale (built from a shorter log) and rebuilds it
    result = json.loads(invoke("runs", "reindex", "--registry", str(registry.root), "--json").stdout)
    assert result["metrics_rebuilt"] == [run.id]
    assert read_records(path) == effective_records(LOG)
    assert list(run.dir.glob(".metrics.h5.*.tmp")) == []
    again = json.loads(invoke("runs", "reindex", "--registry", str(registry.root), "--json").stdout)
    assert again["metrics_rebuilt"] == []  # up to date now


def test_plot_curves_reads_metrics_h5_when_the_log_is_gone(tmp_path):
    pytest.importorskip("matplotlib")
    registry = Registry(tmp_path / "reg").open()
    run = make_run(registry, status="finished", last=None, name="copied")
    for episode in range(1, 41):
        run.append_metrics({"kind": "train", "episodes": episode, "frames": 64 * episode,
                            "swarm_reward": -100.0 + 5 * episode, "drone_reward": -10.0 + 0.5 * episode})
        if episode % 10 == 0:
            run.append_metrics({"kind": "eval", "frames": 64 * episode, "completion_rate": episode / 40,
                                "collision_rate": 0.1})
    h5 = rebuild_metrics_h5(run)
    run.metrics_path.unlink()
    from ldectl.cli.plot_sources import training_curve_lines

    (from_run,), (from_file,) = training_curve_lines(registry, ["copied", str(h5)])
    for curves in (from_run, from_file):
        x, y = curves.curves["swarm"]
        assert list(x) == list(range(1, 41)) and y[0] == -95.0
        assert list(curves.curves["completion"][1]) == [25.0, 50.0, 75.0, 100.0]
    out = tmp_path / "curves.png"
    result = invoke("plot", "curves", "copied", "--out", str(out), "--registry", str(registry.root), "--json")
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 10_000


def test_the_spec_names_the_compressions_the_checkpoint_writer_knows():
    from typing import get_args

    from ldectl.store.compression import COMPRESSIONS

    assert get_args(TrainingSpec.model_fields["replay_compression"].annotation) == COMPRESSIONS
    assert TrainingSpec().replay_compression in COMPRESSIONS and TrainingSpec().keep_replay is False
