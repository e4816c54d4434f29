"""Checkpoints, the run registry and its index (ldectl.store)."""

from __future__ import annotations

import json
import logging
import multiprocessing
import re
import sqlite3
import subprocess
import sys
from datetime import datetime, timedelta, timezone
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch import nn

from ldectl.errors import CheckpointError, RunNotFoundError, UsageError
from ldectl.store import checkpoint as checkpoint_module
from ldectl.store.checkpoint import load_checkpoint, save_checkpoint
from ldectl.store.durable import atomic_replace, atomic_write_text
from ldectl.store.registry import RUN_ID_RE, Registry, Run
from ldectl.store.state_tensors import join_state, restore_rng_state, rng_state_tensors, split_state

SPEC = "algo: lde-maddpg\nscenario: s7\nformation: diamond-9\n"


def _sample_tensors() -> dict[str, torch.Tensor | np.ndarray]:
    generator = torch.Generator().manual_seed(3)
    return {
        "actor/net.0.weight": torch.randn(5, 4, generator=generator),
        "actor/net.0.bias": torch.randn(5, generator=generator),
        "critic.q/deep/nesting/w": torch.randn(2, 3, 2, generator=generator, dtype=torch.float64),
        "counts": torch.arange(-3, 9, dtype=torch.int64).reshape(3, 4),
        "mask": torch.tensor([[True, False, True]]),
        "rng/torch_cpu": torch.get_rng_state(),
        "scalar": torch.tensor(2.5),
        "empty": torch.zeros(0, 3),
        "half": torch.tensor([1.5, -0.25], dtype=torch.float16),
        "from_numpy": np.arange(6, dtype=np.int32).reshape(2, 3),
    }


def _save(path: Path, **overrides: object) -> str:
    args: dict = {
        "tensors": _sample_tensors(),
        "attrs": {"run_id": "r", "step": 7, "spec_hash": "abc", "score": 0.125, "flag": True},
        "spec_text": SPEC,
        "json_blobs": {"counters": {"episodes": 3, "lr": [1e-3, 2e-4]}},
    }
    args.update(overrides)
    return save_checkpoint(path, **args)


# ---------------------------------------------------------------------------
# checkpoints


def test_checkpoint_round_trip_is_exact(tmp_path: Path) -> None:
    path = tmp_path / "step_7.h5"
    digest = _save(path)
    loaded = load_checkpoint(path)

    expected = _sample_tensors()
    assert set(loaded.tensors) == set(expected)
    for key, value in expected.items():
        original = torch.from_numpy(value) if isinstance(value, np.ndarray) else value
        got = loaded.tensors[key]
        assert got.dtype == original.dtype, key
        assert got.shape == original.shape, key
        assert torch.equal(got, original), key
    assert loaded.spec_text == SPEC
    assert loaded.json_blobs == {"counters": {"episodes": 3, "lr": [1e-3, 2e-4]}}
    assert loaded.attrs["step"] == 7 and isinstance(loaded.attrs["step"], int)
    assert loaded.attrs["flag"] is True
    assert loaded.attrs["format"] == "ldectl.checkpoint"
    assert loaded.attrs["format_version"] == checkpoint_module.FORMAT_VERSION
    assert loaded.content_sha256 == digest and re.fullmatch(r"[0-9a-f]{64}", digest)


def test_save_is_atomic_and_write_once(tmp_path: Path) -> None:
    path = tmp_path / "step_1.h5"
    _save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["step_1.h5"]
    with pytest.raises(CheckpointError, match="write-once"):
        _save(path)
    _save(path, overwrite=True, spec_text="other")
    assert load_checkpoint(path).spec_text == "other"
    assert not list(tmp_path.glob("*.tmp"))


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path: Path) -> None:
    path = tmp_path / "manifest.json"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError, match="crash"), atomic_replace(path) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".tmp")
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
    atomic_write_text(path, "new")
    assert path.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["manifest.json"]


def test_save_refuses_bad_keys_and_attrs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="nests under"):
        _save(tmp_path / "a.h5", tensors={"a": torch.ones(1), "a/b": torch.ones(1)})
    with pytest.raises(ValueError, match="invalid part"):
        _save(tmp_path / "b.h5", tensors={"../x": torch.ones(1)})
    with pytest.raises(ValueError, match="reserved"):
        _save(tmp_path / "c.h5", attrs={"format": "mine"})
    with pytest.raises(TypeError, match="bfloat16"):
        _save(tmp_path / "d.h5", tensors={"x": torch.ones(2, dtype=torch.bfloat16)})
    assert not list(tmp_path.iterdir())


def _train_step(model: nn.Module, optimizer: torch.optim.Optimizer, x: torch.Tensor, y: torch.Tensor) -> None:
    optimizer.zero_grad()
    loss = ((model(x) - y) ** 2).mean()
    loss.backward()
    optimizer.step()


def test_adam_resume_is_bit_exact(tmp_path: Path) -> None:
    torch.manual_seed(0)
    x, y = torch.randn(16, 4), torch.randn(16, 3)
    model = nn.Linear(4, 3)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2, betas=(0.8, 0.95))
    _train_step(model, optimizer, x, y)
    _train_step(model, optimizer, x, y)

    model_tensors, model_blob = split_state(model.state_dict(), "model")
    optimizer_tensors, optimizer_blob = split_state(optimizer.state_dict(), "optimizer")
    path = tmp_path / "step_2.h5"
    save_checkpoint(
        path,
        tensors={**model_tensors, **optimizer_tensors},
        attrs={"step": 2},
        spec_text="",
        json_blobs={"model": model_blob, "optimizer": optimizer_blob},
    )

    loaded = load_checkpoint(path)
    resumed = nn.Linear(4, 3)
    resumed.load_state_dict(join_state(loaded.tensors, loaded.json_blobs["model"]))
    resumed_optimizer = torch.optim.Adam(resumed.parameters(), lr=0.5)
    resumed_optimizer.load_state_dict(join_state(loaded.tensors, loaded.json_blobs["optimizer"]))
    assert resumed_optimizer.param_groups[0]["lr"] == 1e-2
    assert tuple(resumed_optimizer.param_groups[0]["betas"]) == (0.8, 0.95)

    _train_step(model, optimizer, x, y)
    _train_step(resumed, resumed_optimizer, x, y)
    for original, restored in zip(model.parameters(), resumed.parameters(), strict=True):
        assert torch.equal(original, restored)
    for p, q in zip(optimizer.state.values(), resumed_optimizer.state.values(), strict=True):
        assert all(torch.equal(p[k], q[k]) for k in ("step", "exp_avg", "exp_avg_sq"))


def test_rng_state_round_trip(tmp_path: Path) -> None:
    generator = torch.Generator().manual_seed(11)
    path = tmp_path / "rng.h5"
    save_checkpoint(path, tensors=rng_state_tensors({"env": generator}), attrs={}, spec_text="")
    expected = (torch.rand(5), torch.rand(5, generator=generator))

    torch.manual_seed(999)
    generator.manual_seed(999)
    restore_rng_state(load_checkpoint(path).tensors, {"env": generator})
    assert torch.equal(torch.rand(5), expected[0])
    assert torch.equal(torch.rand(5, generator=generator), expected[1])


def test_flipped_data_byte_is_detected(tmp_path: Path) -> None:
    path = tmp_path / "step_1.h5"
    _save(path, tensors={"big": torch.arange(4096, dtype=torch.float32)})
    with h5py.File(path, "r") as f:
        dataset = f["tensors/big"]
        offset, size = dataset.id.get_offset(), dataset.id.get_storage_size()
    data = bytearray(path.read_bytes())
    data[offset + size // 2] ^= 0x40
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="content hash mismatch"):
        load_checkpoint(path)


def test_truncated_missing_and_foreign_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "step_1.h5"
    _save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as excinfo:
        load_checkpoint(path)
    assert excinfo.value.where == str(path) and excinfo.value.fix

    missing = tmp_path / "nope.h5"
    with pytest.raises(CheckpointError, match="not found") as excinfo:
        load_checkpoint(missing)
    assert excinfo.value.where == str(missing)

    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5 at all" * 100)
    with pytest.raises(CheckpointError, match="not an HDF5 file"):
        load_checkpoint(garbage)


def test_wrong_format_and_newer_major_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    _save(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format"] = "something.else"
    with pytest.raises(CheckpointError, match="not an ldectl checkpoint"):
        load_checkpoint(path)

    path = tmp_path / "b.h5"
    _save(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = "2.0"
    with pytest.raises(CheckpointError) as excinfo:
        load_checkpoint(path)
    assert "checkpoint format 2.0 is newer than this ldectl (1.x)" in str(excinfo.value)
    assert "upgrade ldectl" in str(excinfo.value)


def test_newer_minor_version_is_accepted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.h5"
    monkeypatch.setattr(checkpoint_module, "FORMAT_VERSION", "1.9")
    _save(path)
    monkeypatch.undo()
    assert load_checkpoint(path).attrs["format_version"] == "1.9"


def test_links_and_external_storage_are_refused(tmp_path: Path) -> None:
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.ones(3)
    raw = tmp_path / "raw.bin"
    raw.write_bytes(np.ones(4, dtype="<f4").tobytes())

    for name, plant in (
        ("external link", lambda f: f["tensors"].__setitem__("evil", h5py.ExternalLink(str(other), "/x"))),
        ("soft link", lambda f: f.__setitem__("alias", h5py.SoftLink("/spec"))),
        (
            "another file",
            lambda f: f.create_dataset("tensors/ext", shape=(4,), dtype="<f4", external=[(str(raw), 0, 16)]),
        ),
    ):
        path = tmp_path / f"{name.replace(' ', '_')}.h5"
        _save(path)
        with h5py.File(path, "r+") as f:
            plant(f)
        with pytest.raises(CheckpointError, match=name):
            load_checkpoint(path)


# ---------------------------------------------------------------------------
# registry


def _stepping_clock(start: datetime, step: timedelta):
    moments = iter(start + i * step for i in range(10_000))
    return lambda: next(moments)


def _new_run(registry: Registry, name: str | None = None, **kwargs: object) -> Run:
    args: dict = {"spec_text": SPEC, "name": name, "algo": "lde-maddpg", "scenario": "s7", "formation": "diamond-9", "seed": 0}
    args.update(kwargs)
    return registry.new_run(**args)


def test_run_ids_sort_by_time_and_are_unique(tmp_path: Path) -> None:
    start = datetime(2026, 12, 13, 16, 51, tzinfo=timezone.utc)
    registry = Registry(tmp_path / "reg", clock=_stepping_clock(start, timedelta(milliseconds=499)))
    ids = [_new_run(registry).id for _ in range(5)]
    assert ids == sorted(ids)
    assert ids[0].startswith("20261213T165100Z-000") and ids[1].startswith("20261213T165100Z-1f3")
    assert all(RUN_ID_RE.match(run_id) for run_id in ids)

    same_millisecond = Registry(tmp_path / "reg", clock=lambda: start)
    more = [_new_run(same_millisecond).id for _ in range(30)]
    assert len(set(ids + more)) == 35
    assert sorted(p.name for p in (tmp_path / "reg" / "runs").iterdir()) == sorted(ids + more)
    assert (tmp_path / "reg" / "FORMAT").read_text() == "ldectl-registry 1\n"


@pytest.mark.parametrize("label", ["../etc", "a b", "x" * 129, "", "a/b", "20261213T165100Z-3f9a1c"])
def test_invalid_labels_are_rejected(tmp_path: Path, label: str) -> None:
    with pytest.raises(UsageError):
        _new_run(Registry(tmp_path), name=label)
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())


def test_get_by_id_and_label(tmp_path: Path) -> None:
    registry = Registry(tmp_path)
    first = _new_run(registry, name="baseline.v1")
    _new_run(registry, name="twin")
    _new_run(registry, name="twin")

    assert registry.get(first.id).manifest == first.manifest
    assert registry.get("baseline.v1").id == first.id
    with pytest.raises(UsageError, match="names 2 runs"):
        registry.get("twin")
    for unknown in ("xyz", "../runs", "20990101T000000Z-000000"):
        with pytest.raises(RunNotFoundError) as excinfo:
            registry.get(unknown)
        assert excinfo.value.what == f"run {unknown!r} not found"
        assert excinfo.value.where == str(tmp_path)
        assert "ldectl runs list" in excinfo.value.fix


def test_registry_open_refusals(tmp_path: Path) -> None:
    newer = tmp_path / "newer"
    newer.mkdir()
    (newer / "FORMAT").write_text("ldectl-registry 2\n")
    with pytest.raises(CheckpointError, match="newer"):
        Registry(newer).open()

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("...")
    with pytest.raises(CheckpointError, match="not an ldectl registry"):
        Registry(foreign).open()

    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "README.md").write_text("# registry\n")
    Registry(shipped).open()
    assert (shipped / "FORMAT").is_file()

    with pytest.raises(RunNotFoundError, match="registry not found"):  # exit 5 in every command
        Registry(tmp_path / "absent").open(create=False)


def test_manifest_update_is_atomic_and_checked(tmp_path: Path) -> None:
    registry = Registry(tmp_path)
    run = _new_run(registry, name="m")
    assert run.manifest["status"] == "created"
    assert run.spec_text() == SPEC

    run.update_manifest(status="running", step=10, final_metrics={"collision_rate": 0.1})
    on_disk = json.loads(run.manifest_path.read_text())
    assert on_disk["status"] == "running" and on_disk["step"] == 10
    assert on_disk["final_metrics"] == {"collision_rate": 0.1}
    assert on_disk["updated_at"] >= on_disk["created_at"]
    assert sorted(p.name for p in run.dir.iterdir()) == [".manifest.lock", "checkpoints", "evals", "manifest.json", "spec.yaml"]
    assert Registry(tmp_path).get(run.id).manifest["status"] == "running"

    with pytest.raises(ValueError, match="status"):
        run.update_manifest(status="exploded")
    with pytest.raises(ValueError, match="fixed"):
        run.update_manifest(run_id="other")
    assert json.loads(run.manifest_path.read_text())["status"] == "running"


def test_metrics_append_and_truncated_last_line(tmp_path: Path) -> None:
    run = _new_run(Registry(tmp_path))
    assert run.read_metrics() == []
    for step in range(3):
        run.append_metrics({"step": step, "loss": np.float32(0.5) * step})
    with open(run.metrics_path, "ab") as f:
        f.write(b'{"step": 3, "lo')  # a crash mid-write
    assert [r["step"] for r in run.read_metrics()] == [0, 1, 2]

    run.append_metrics({"step": 4})
    assert [r["step"] for r in run.read_metrics()] == [0, 1, 2, 4]
    assert run.read_metrics()[2]["loss"] == 1.0


def _write_step(run: Run, step: int) -> Path:
    path = run.checkpoint_path(step)
    save_checkpoint(path, tensors={"w": torch.full((2,), float(step))}, attrs={"run_id": run.id, "step": step}, spec_text=SPEC)
    return path


def test_checkpoint_pruning_keeps_best_and_last_three(tmp_path: Path) -> None:
    run = _new_run(Registry(tmp_path))
    with pytest.raises(CheckpointError, match="no checkpoint yet"):
        run.resolve_checkpoint("last")
    for step in range(1, 7):
        run.record_checkpoint(step, _write_step(run, step), best=step == 2, score=float(step) if step == 2 else None)

    files = sorted(p.name for p in (run.dir / "checkpoints").iterdir())
    assert files == ["step_2.h5", "step_4.h5", "step_5.h5", "step_6.h5"]
    assert run.resolve_checkpoint("best").name == "step_2.h5"
    assert run.resolve_checkpoint("last").name == "step_6.h5"
    assert run.manifest["best_score"] == 2.0 and run.manifest["step"] == 6

    # A damaged new checkpoint is refused before anything is pruned or repointed.
    damaged = _write_step(run, 7)
    damaged.write_bytes(damaged.read_bytes()[:200])
    with pytest.raises(CheckpointError):
        run.record_checkpoint(7, damaged, best=True, score=9.0)
    assert run.resolve_checkpoint("last").name == "step_6.h5"
    assert len(list((run.dir / "checkpoints").iterdir())) == 5

    # Resuming discards what was never recorded.
    assert [p.name for p in run.discard_unrecorded_checkpoints()] == ["step_7.h5"]
    with pytest.raises(CheckpointError, match="not inside"):
        run.record_checkpoint(8, tmp_path / "elsewhere.h5", best=False)


def test_best_falls_back_to_last(tmp_path: Path) -> None:
    run = _new_run(Registry(tmp_path))
    run.record_checkpoint(3, _write_step(run, 3), best=False)
    assert run.resolve_checkpoint("best").name == "step_3.h5"


def test_eval_paths_are_recorded(tmp_path: Path) -> None:
    run = _new_run(Registry(tmp_path))
    eval_id, path = run.new_eval_path()
    assert path.parent == run.dir / "evals" and path.name == f"{eval_id}.h5"
    with pytest.raises(CheckpointError, match="missing"):
        run.record_eval(eval_id, path, {})
    path.write_bytes(b"written by the evaluation runner")
    meta = {
        "scenario": "s7",
        "formation": "diamond-9",
        "episodes": 10,
        "seed": 0,
        "random": False,
        "summary": {"collision_rate": 0.0},
    }
    run.record_eval(eval_id, path, meta)
    run.record_eval(eval_id, path, {**meta, "episodes": 20})
    (entry,) = run.manifest["evals"]
    assert entry["eval_id"] == eval_id and entry["path"] == f"evals/{eval_id}.h5" and entry["episodes"] == 20


def test_run_key_finds_the_run_to_resume(tmp_path: Path) -> None:
    registry = Registry(tmp_path)
    run = _new_run(registry, run_key="sweep1:maddpg:s7:seed=0")
    assert registry.find_by_key("sweep1:maddpg:s7:seed=0").id == run.id
    assert registry.find_by_key("other") is None
    with pytest.raises(UsageError, match="already belongs"):
        _new_run(registry, run_key="sweep1:maddpg:s7:seed=0")


def test_index_is_used_when_fresh_and_rebuilt_when_stale(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    start = datetime(2026, 12, 13, 16, 51, tzinfo=timezone.utc)
    registry = Registry(tmp_path, clock=_stepping_clock(start, timedelta(seconds=1)))
    runs = [_new_run(registry, name=f"r{i}") for i in range(3)]
    assert [m["run_id"] for m in registry.list_runs()] == [r.id for r in runs]

    # Fresh: served without reading a single manifest.
    monkeypatch.setattr(Registry, "_read_manifests", lambda self, stamps: pytest.fail("index was fresh"))
    assert len(registry.list_runs()) == 3
    monkeypatch.undo()

    # Stale: another process changed a manifest behind this registry's back.
    Registry(tmp_path).get(runs[1].id).update_manifest(status="failed")
    assert registry.list_runs()[1]["status"] == "failed"

    # Deleted or corrupted index: rebuilt automatically.
    (tmp_path / "index.sqlite").unlink()
    assert len(registry.list_runs()) == 3
    assert (tmp_path / "index.sqlite").is_file()
    for suffix in ("", "-wal", "-shm"):
        Path(f"{tmp_path / 'index.sqlite'}{suffix}").unlink(missing_ok=True)
    (tmp_path / "index.sqlite").write_bytes(b"\x00garbage" * 512)
    assert [m["name"] for m in registry.list_runs()] == ["r0", "r1", "r2"]
    assert registry.reindex() == 3


def test_busy_index_never_fails_a_job(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    registry = Registry(tmp_path)
    run = _new_run(registry)
    with sqlite3.connect(tmp_path / "index.sqlite") as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    registry.index.busy_timeout_s = 0.05
    blocker = sqlite3.connect(tmp_path / "index.sqlite", isolation_level=None)
    blocker.execute("BEGIN EXCLUSIVE")
    try:
        with caplog.at_level(logging.WARNING, logger="ldectl.store.index"):
            run.update_manifest(status="running")
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    assert "unavailable" in caplog.text
    assert json.loads(run.manifest_path.read_text())["status"] == "running"
    with run.writer_lock():  # a live writer: the run lists as running (a dead one's would list as interrupted)
        assert registry.list_runs()[0]["status"] == "running"  # the stale row is noticed and rebuilt


def test_importing_the_registry_does_not_import_torch() -> None:
    code = "import sys, ldectl.store; ldectl.store.Registry; print('torch' in sys.modules)"
    repo_root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=repo_root)
    assert result.stdout.strip() == "False"


def test_remove_deletes_the_folder_and_the_row(tmp_path: Path) -> None:
    registry = Registry(tmp_path)
    keep, doomed = _new_run(registry, name="keep"), _new_run(registry, name="doomed")
    assert registry.remove("doomed") == doomed.id
    assert not doomed.dir.exists()
    assert [m["run_id"] for m in registry.list_runs()] == [keep.id]
    with pytest.raises(RunNotFoundError):
        registry.get(doomed.id)
    assert sorted(p.name for p in registry.runs_dir.iterdir()) == [keep.id]


def _create_run_worker(root: str, index: int, barrier: multiprocessing.synchronize.Barrier) -> None:
    """Runs in a spawned process: create a run and record one checkpoint."""
    registry = Registry(Path(root))
    barrier.wait(timeout=60)
    run = _new_run(registry, name=f"worker-{index}", seed=index)
    run.update_manifest(status="running")
    run.record_checkpoint(1, _write_step(run, 1), best=True, score=float(index))
    run.append_metrics({"step": 1, "worker": index})
    run.update_manifest(status="finished")


def test_concurrent_runs_from_four_processes(tmp_path: Path) -> None:
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(4)
    workers = [context.Process(target=_create_run_worker, args=(str(tmp_path), i, barrier)) for i in range(4)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=120)
    assert [worker.exitcode for worker in workers] == [0, 0, 0, 0]

    registry = Registry(tmp_path)
    manifests = registry.list_runs()
    assert sorted(m["name"] for m in manifests) == [f"worker-{i}" for i in range(4)]
    assert {m["status"] for m in manifests} == {"finished"}
    for manifest in manifests:
        run = registry.get(manifest["run_id"])
        assert load_checkpoint(run.resolve_checkpoint("best")).attrs["run_id"] == run.id
        assert run.read_metrics()[0]["worker"] == manifest["seed"]
    assert registry.reindex() == 4
