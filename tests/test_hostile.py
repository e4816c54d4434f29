"""Hostile input: files and names built to hang, exhaust memory or crash the tool. Each must end in a documented
exit code with one ``Error:`` line, in bounded CPU time and memory.

Every command runs in a forked child (``child_process``) whose cost the
kernel reports: CPU seconds (not wall-clock time, which a busy machine
stretches) and peak memory above the test process's. The bounds are far
below what the unguarded code spent (a 543-byte alias bomb took 50 s and
3 GB; 272 bytes added to a checkpoint cost 2.3 GB) and far above what a
refusal needs.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import h5py
import pytest
import torch
from child_process import Outcome, run_cli
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.specs.limits import MAX_EPISODE_STEPS, MAX_LAYER_WIDTH, MAX_SPEC_NODES, MAX_SPEED, MIN_DT, SEED_MAX
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry, new_run_id

pytestmark = pytest.mark.usefixtures("one_thread")

CPU_BOUND_S = 20.0
MEMORY_BOUND_MB = 256.0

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
                 "checkpoint_every": 10**9, "log_every": 80, "keep_replay": True},  # resumed from older checkpoints below
    "device": "cpu",
}


def bounded(outcome: Outcome, code: int) -> str:
    """Assert the exit code, the CPU and memory bounds and one error line (for a non-zero code); return the line."""
    assert not outcome.hung, "the command hung"
    assert outcome.code == code, (outcome.code, outcome.stderr[-2000:])
    assert outcome.cpu_s < CPU_BOUND_S, outcome.cpu_s
    assert outcome.rss_growth_mb < MEMORY_BOUND_MB, outcome.rss_growth_mb
    return outcome.one_error_line() if code else ""


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A registry with one finished run of TINY (checkpoints step_80 and step_160), and the config file."""
    root = tmp_path_factory.mktemp("hostile")
    config = root / "tiny.yaml"
    config.write_text(json.dumps(TINY))
    registry = root / "registry"
    result = CliRunner().invoke(app, ["train", "--config", str(config), "--registry", str(registry), "--json"])
    assert result.exit_code == 0, result.output
    return registry, config, json.loads(result.stdout)["run_id"]


@pytest.fixture
def copy(template, tmp_path):
    source, config, run_id = template
    registry = tmp_path / "registry"
    shutil.copytree(source, registry)
    return registry, config, run_id


# -- 1. spec files ----------------------------------------------------------------------------------------


def _alias_bomb() -> str:
    """A 543-byte-class "billion laughs": nine levels of nine aliases, 9^9 values once expanded, in a typed field."""
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for level, name in enumerate("bcdefghi"):
        previous = "abcdefghi"[level]
        lines.append(f"{name}: &{name} [{', '.join([f'*{previous}'] * 9)}]")
    return "x-bomb:\n" + "\n".join(f"  {line}" for line in lines) + "\nseed: *i\n"


def _experiment(**changes: object) -> str:
    return json.dumps({**TINY, **changes})


def _with(section: str, **fields: object) -> dict:
    return {**TINY[section], **fields}  # type: ignore[dict-item]


SPEC_CASES = {
    "alias bomb": (_alias_bomb(), f"more than {MAX_SPEC_NODES} values"),
    "recursive alias": ("scenario: &s {kind: fixed, obstacles: [*s]}\n", "refers to a value that contains it"),
    "half a megabyte in a typed field": (_experiment(seed="7" * 500_000 + "x"), "seed"),
    "episode steps overflow": (
        _experiment(scenario={**TINY["scenario"], "episode": {"t_max": 1e308, "dt": 1e-3}}), "t_max / dt"),
    "tiny dt": (_experiment(scenario={**TINY["scenario"], "episode": {"t_max": 2.0, "dt": 5e-324}}), f"{MIN_DT}"),
    "hold time overflow": (
        _experiment(scenario={**TINY["scenario"], "episode": {"t_max": 2.0, "hold_time": 1e308}}), "hold_time / dt"),
    "more steps than allowed": (
        _experiment(scenario={**TINY["scenario"], "episode": {"t_max": MAX_EPISODE_STEPS * 0.1 + 1, "dt": 0.1}}), "t_max"),
    "huge v_max": (_experiment(scenario={**TINY["scenario"], "drone": {"v_max": 1e300}}), f"{MAX_SPEED:g}"),
    "a billion environments": (_experiment(training=_with("training", num_envs=10**9)), "num_envs"),
    "a billion-wide layer": (_experiment(algorithm=_with("algorithm", actor_hidden=[10**9])), f"{MAX_LAYER_WIDTH}"),
    "action tape too large": (
        _experiment(scenario={**TINY["scenario"], "episode": {"t_max": 1000.0}}, training=_with("training", num_envs=20000)),
        "action tape"),
    "seeds past 2^63": (_experiment(seed=2**40), "2^63"),
    "a label with a trailing newline": (_experiment(name="tiny\n"), "name"),
    "a label that is a path": (_experiment(name="../../etc/x"), "name"),
}


@pytest.mark.parametrize("case", list(SPEC_CASES))
def test_hostile_spec_files_are_refused_at_validate_and_train_alike(case, tmp_path):
    text, expected = SPEC_CASES[case]
    spec = tmp_path / "spec.yaml"
    spec.write_text(text)
    line = bounded(run_cli(["validate", str(spec)]), 3)
    assert expected in line and len(line) < 1500, line
    registry = tmp_path / "registry"
    train_line = bounded(run_cli(["train", "--config", str(spec), "--registry", str(registry)]), 3)
    assert expected in train_line
    assert not (registry / "runs").exists()  # refused before any run folder is made


@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_spec_paths_that_are_not_regular_files_never_block(kind, tmp_path):
    if kind == "fifo":
        path = tmp_path / "pipe.yaml"
        os.mkfifo(path)  # nobody writes: a plain open() would wait for ever
        expected = "FIFO"
    elif kind == "device":
        path, expected = Path("/dev/zero"), "character device"  # never ends: a plain read() would fill the memory
    else:
        path, expected = tmp_path / "folder.yaml", "folder"
        path.mkdir()
    assert expected in bounded(run_cli(["train", "--config", str(path), "--registry", str(tmp_path / "r")]), 3)
    assert expected in bounded(run_cli(["scenarios", "show", str(path)]), 3)


def test_eval_counts_that_would_not_fit_are_refused_before_allocating(tmp_path):
    assert "--episodes" in bounded(run_cli(["eval", "straight", "--episodes", str(10**9)]), 3)
    assert "seed" in bounded(run_cli(["eval", "straight", "--episodes", "4", "--seed", str(SEED_MAX)]), 3)
    long = tmp_path / "long.yaml"
    long.write_text(json.dumps({**TINY["scenario"], "episode": {"t_max": 9000.0}}))
    line = bounded(run_cli(["eval", "straight", "--scenario", str(long), "--episodes", "4000",
                            "--save-trajectories", str(tmp_path / "t.h5")]), 3)
    assert "recording" in line and not (tmp_path / "t.h5").exists()


# -- 2. damaged manifests -------------------------------------------------------------------------------------

MANIFEST_CASES = {
    "deep JSON": lambda m: '{"schema_version": 1, "x": ' + "[" * 100_000 + "]" * 100_000 + "}",
    "a 4000-digit seed": lambda m: json.dumps(m).replace(f'"seed": {m["seed"]}', '"seed": 1' + "0" * 4000),
    "a 5000-digit number": lambda m: json.dumps(m).replace(f'"seed": {m["seed"]}', '"seed": 1' + "0" * 5000),
    "checkpoints is a list": lambda m: json.dumps({**m, "checkpoints": []}),
    "last is a number": lambda m: json.dumps({**m, "checkpoints": {"last": 5, "best": None}}),
    "last points outside": lambda m: json.dumps({**m, "checkpoints": {"last": "../../../../etc/passwd", "best": None}}),
    "evals is a mapping": lambda m: json.dumps({**m, "evals": {}}),
    "an eval is a number": lambda m: json.dumps({**m, "evals": [5]}),
    "name is a mapping": lambda m: json.dumps({**m, "name": {"a": 1}}),
    "unknown status": lambda m: json.dumps({**m, "status": "exploded"}),
    "best_score is infinite": lambda m: json.dumps({**m, "best_score": float("inf")}),
    "cut short": lambda m: json.dumps(m)[:200],
    "empty": lambda m: "",
    "missing": None,
    "a FIFO": "fifo",
}


@pytest.mark.parametrize("case", list(MANIFEST_CASES))
def test_one_damaged_manifest_never_breaks_the_others(copy, case):
    registry, _, good = copy
    damaged = new_run_id(Registry(registry).clock())
    shutil.copytree(registry / "runs" / good, registry / "runs" / damaged)
    manifest_path = registry / "runs" / damaged / "manifest.json"
    manifest = {**json.loads(manifest_path.read_text()), "run_id": damaged}
    make = MANIFEST_CASES[case]
    manifest_path.unlink()
    if make == "fifo":
        os.mkfifo(manifest_path)
    elif make is not None:
        manifest_path.write_text(make(manifest))
    good_bytes = {p: p.read_bytes() for p in (registry / "runs" / good).rglob("*") if p.is_file()}
    r = str(registry)

    listed = run_cli(["runs", "list", "--registry", r, "--json"])
    bounded(listed, 0)
    assert listed.stderr == ""  # --json: no warnings either
    payload = json.loads(listed.stdout)
    assert [(row["run_id"], row["status"]) for row in payload["runs"]] == [(good, "finished")]
    assert [d["run_id"] for d in payload["damaged"]] == [damaged]
    table = run_cli(["runs", "list", "--registry", r])
    bounded(table, 0)
    assert f"damaged run {damaged}" in table.stderr
    bounded(run_cli(["runs", "reindex", "--registry", r]), 0)
    for command in (["runs", "show", damaged], ["eval", damaged, "--episodes", "2"], ["train", "--resume", damaged]):
        line = bounded(run_cli([*command, "--registry", r]), 4)
        assert "manifest" in line, line
    bounded(run_cli(["runs", "rm", damaged, "--registry", r, "--yes"]), 0)
    assert not (registry / "runs" / damaged).exists()
    assert {p: p.read_bytes() for p in (registry / "runs" / good).rglob("*") if p.is_file()} == good_bytes
    bounded(run_cli(["eval", good, "--episodes", "2", "--registry", r, "--json"]), 0)


# -- 5. crafted HDF5 ---------------------------------------------------------------------------------------------

H5_CASES = ["a dataset declaring 5e8 elements", "a compressed dataset", "a text dataset of many strings",
            "a dataset compressed beyond gzip's ratio"]


@pytest.mark.parametrize("case", H5_CASES)
def test_crafted_checkpoints_are_refused_before_allocating(copy, case):
    registry, _, run_id = copy
    checkpoint = Registry(registry).get(run_id).resolve_checkpoint("best")
    size = checkpoint.stat().st_size
    with h5py.File(checkpoint, "a") as f:
        if case == H5_CASES[0]:
            f["tensors"].create_dataset("zz_declared", shape=(5 * 10**8,), dtype="float32")  # never allocated
        elif case == H5_CASES[1]:  # a filter ldectl writes (replay segments): read, and refused by the content hash
            f["tensors"].create_dataset("zz_packed", data=torch.zeros(10**6).numpy(), compression="gzip")
        elif case == H5_CASES[3]:  # chunks never written: 4 GB of fill values behind a few bytes
            f["tensors"].create_dataset("zz_packed", shape=(10**9,), dtype="float32", chunks=(2**20,), compression="gzip")
        else:
            f["json"].create_dataset("zz_many", shape=(10**7,), dtype=h5py.string_dtype())
    assert checkpoint.stat().st_size < size + 64 * 1024  # a few added bytes
    line = bounded(run_cli(["eval", run_id, "--episodes", "2", "--registry", str(registry)]), 4)
    assert str(checkpoint) in line and ("declare" in line or "hash mismatch" in line or "scalar" in line), line


def test_a_damaged_hdf5_file_is_one_error_line(copy):
    registry, _, run_id = copy
    last = Registry(registry).get(run_id).resolve_checkpoint("last")
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 3])  # HDF5's own errors span many lines
    line = bounded(run_cli(["eval", run_id, "--checkpoint", "last", "--episodes", "2", "--registry", str(registry)]), 4)
    assert "--checkpoint step_N" in line


# -- 7. contract details -----------------------------------------------------------------------------------------


def test_labels_and_run_ids_with_a_trailing_newline_are_refused(copy):
    registry, config, run_id = copy
    r = str(registry)
    assert "--name" in bounded(run_cli(["train", "--config", str(config), "--name", "tiny\n", "--registry", r]), 2)
    assert len(list((registry / "runs").iterdir())) == 1
    for command in (["runs", "show", f"{run_id}\n"], ["eval", f"{run_id}\n", "--episodes", "2"],
                    ["runs", "rm", f"{run_id}\n", "--yes"], ["train", "--resume", f"{run_id}\n"]):
        bounded(run_cli([*command, "--registry", r]), 5)
    assert (registry / "runs" / run_id).is_dir()


def test_json_output_keeps_stderr_free_of_warnings(copy):
    registry, _, _ = copy

    def warn_while_listing() -> None:
        from ldectl.store import registry as registry_module

        list_runs = registry_module.Registry.list_runs

        def noisy(self):  # type: ignore[no-untyped-def]
            warnings.warn("a library warning", UserWarning, stacklevel=1)
            registry_module.logger.warning("a library log message")
            return list_runs(self)

        registry_module.Registry.list_runs = noisy  # type: ignore[method-assign]

    plain = run_cli(["runs", "list", "--registry", str(registry)], before=warn_while_listing)
    assert plain.code == 0 and "a library warning" in plain.stderr and "a library log message" in plain.stderr
    quiet = run_cli(["runs", "list", "--registry", str(registry), "--json"], before=warn_while_listing)
    assert quiet.code == 0 and quiet.stderr == ""
    assert json.loads(quiet.stdout)["schema_version"] == 1


def test_a_stored_spec_that_no_longer_validates_is_one_error_line(copy):
    registry, _, run_id = copy
    spec = registry / "runs" / run_id / "spec.yaml"
    text = spec.read_text().replace("batch_size: 32", "batch_size: -1\n  bogus_field: 3")
    assert text != spec.read_text()
    spec.write_text(text)
    manifest = (registry / "runs" / run_id / "manifest.json").read_bytes()
    line = bounded(run_cli(["train", "--resume", run_id, "--steps", "240", "--registry", str(registry)]), 4)
    assert "stored experiment spec is unreadable" in line and "batch_size" in line
    assert (registry / "runs" / run_id / "manifest.json").read_bytes() == manifest  # not marked failed


@pytest.mark.parametrize("command", [
    ["runs", "list"], ["runs", "show", "some-run"], ["runs", "rm", "some-run", "--yes"], ["runs", "reindex"],
    ["eval", "some-run", "--episodes", "2"], ["train", "--resume", "some-run"], ["compare", "some-run", "--episodes", "2"],
    ["plot", "curves", "some-run", "--out", "x.png"],
])
def test_a_missing_registry_is_exit_5_in_every_command(command, tmp_path):
    bounded(run_cli([*command, "--registry", str(tmp_path / "nowhere")]), 5)
    assert not (tmp_path / "nowhere").exists()


def test_an_older_checkpoint_stands_in_for_a_damaged_last(copy):
    registry, _, run_id = copy
    run = Registry(registry).get(run_id)
    last = run.resolve_checkpoint("last")
    assert last.name == "step_160.h5"
    whole = load_checkpoint(last).tensors
    data = bytearray(last.read_bytes())
    data[len(data) // 2 :] = bytes(len(data) - len(data) // 2)  # the second half zeroed: tensors and hash lost
    last.write_bytes(bytes(data))
    r = str(registry)

    manifest = run.manifest_path.read_bytes()
    advice = bounded(run_cli(["train", "--resume", run_id, "--registry", r]), 4)
    assert "--checkpoint step_N" in advice and run.manifest_path.read_bytes() == manifest
    assert "step_80" in bounded(run_cli(["eval", run_id, "--checkpoint", "step_7", "--registry", r]), 4)
    assert "step_N" in bounded(run_cli(["eval", run_id, "--checkpoint", "first", "--registry", r]), 2)
    assert "--resume" in bounded(run_cli(["train", "--checkpoint", "step_80", "--registry", r]), 2)
    bounded(run_cli(["eval", run_id, "--checkpoint", "step_80", "--episodes", "2", "--registry", r, "--json"]), 0)

    resumed = run_cli(["train", "--resume", run_id, "--checkpoint", "step_80", "--registry", r, "--json"])
    bounded(resumed, 0)
    assert (json.loads(resumed.stdout)["status"], json.loads(resumed.stdout)["frames"]) == ("finished", 160)
    rewritten = Registry(registry).get(run_id)
    assert rewritten.manifest["checkpoints"]["last"] == "checkpoints/step_160.h5"
    again = load_checkpoint(rewritten.resolve_checkpoint("last")).tensors  # whole again, and the same state
    assert again.keys() == whole.keys() and all(torch.equal(again[k], whole[k]) for k in whole)
    records = rewritten.read_metrics()
    assert {"kind": "resume", "frames": 80} in [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_every_limit_is_documented_with_its_value():
    from ldectl.specs import limits

    docs = (Path(__file__).parents[1] / "docs" / "robustness.md").read_text()
    names = [name for name in vars(limits) if name.isupper()]
    assert names
    for name in names:
        assert f"`{name}`" in docs, name
