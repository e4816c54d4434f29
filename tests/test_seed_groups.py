"""Seed groups (`train --seeds`): each member is the run its seed trains alone, resumable as a group or alone."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from ldectl.algos import registry as algo_registry
from ldectl.cli.main import app
from ldectl.errors import UsageError
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry
from ldectl.training.group_run import resume_group, train_group
from ldectl.training.run import train
from ldectl.training.seeds import parse_seed_list

pytestmark = pytest.mark.usefixtures("one_thread")

# num_envs a multiple of 32: the simulator's per-drone sums then take the same path for B and G·B environments
TINY = {
    "scenario": {
        "name": "tiny",
        "goal": [8.0, 8.0, 3.0],
        "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]},
        "episode": {"t_max": 2.0},
    },
    "formation": "diamond-9",
    "algorithm": {"kind": "lde-maddpg", "batch_size": 32, "buffer_size": 2000, "actor_hidden": [32], "critic_hidden": [32],
                  "embed_dim": 16, "gat_layers": 2, "gat_heads": 2},
    "budget": {"steps": 384},
    "training": {"num_envs": 32, "warmup_steps": 64, "updates_per_step": 1.5, "eval_every": 192, "eval_episodes": 4,
                 "checkpoint_every": 10**9, "log_every": 96},
    "device": "cpu",
}


def tiny(kind: str = "lde-maddpg", **changes: object) -> ExperimentSpec:
    algorithm = dict(TINY["algorithm"], kind=kind)
    if kind == "maddpg":
        algorithm = {k: v for k, v in algorithm.items() if not k.startswith("gat_")}
    return inline_specs(ExperimentSpec.model_validate({**TINY, "algorithm": algorithm, **changes}))


def last_tensors(registry: Registry, run_id: str) -> dict[str, torch.Tensor]:
    return load_checkpoint(registry.get(run_id).resolve_checkpoint("last")).tensors


def assert_same_run(registry: Registry, a: str, b: str) -> None:
    """Two runs' last checkpoints hold the same learner, policy, generators and world, bit for bit."""
    x, y = last_tensors(registry, a), last_tensors(registry, b)
    assert x.keys() == y.keys()
    differ = [k for k in x if not torch.equal(x[k], y[k])]
    assert not differ, differ[:8]
    evals = [[{k: r.get(k) for k in ("frames", "score", "completion_rate")} for r in registry.get(run).read_metrics()
              if r["kind"] == "eval"] for run in (a, b)]
    assert evals[0] == evals[1] and evals[0]


@pytest.mark.parametrize("kind", ["lde-maddpg", "maddpg"])
def test_each_member_is_the_run_its_seed_trains_alone(tmp_path: Path, kind: str) -> None:
    registry = Registry(tmp_path / "registry")
    spec = tiny(kind)
    group = train_group(spec, [0, 3], registry=registry)
    assert group.batched and group.status == "finished" and [r.seed for r in group.runs] == [0, 3]
    for member in group.runs:
        alone = train(spec.model_copy(update={"seed": member.seed}), registry=registry)
        assert (member.frames, member.updates, member.episodes) == (alone.frames, alone.updates, alone.episodes)
        assert_same_run(registry, member.run_id, alone.run_id)
        manifest = registry.get(member.run_id).manifest
        assert manifest["seed"] == member.seed and manifest["group"]["id"] == group.group_id
        assert manifest["group"]["runs"] == [r.run_id for r in group.runs]


def test_an_episode_budget_ends_members_at_their_own_frame(tmp_path: Path) -> None:
    registry = Registry(tmp_path / "registry")
    spec = tiny(budget={"episodes": 40}, training={**TINY["training"], "eval_every": 10**9})
    group = train_group(spec, [1, 2], registry=registry)
    for member in group.runs:
        assert member.status == "finished" and member.episodes >= 40
        alone = train(spec.model_copy(update={"seed": member.seed}), registry=registry)
        assert (member.frames, member.episodes) == (alone.frames, alone.episodes)
        assert_same_run(registry, member.run_id, alone.run_id)


def stop_after(iterations: int):
    calls = [0]

    def should_stop() -> bool:
        calls[0] += 1
        return calls[0] >= iterations

    return should_stop


def test_an_interrupted_group_resumes_together_or_member_by_member(tmp_path: Path) -> None:
    registry = Registry(tmp_path / "registry")
    spec = tiny()
    whole = train_group(spec, [0, 1], registry=registry)
    cut = train_group(spec, [0, 1], registry=registry, should_stop=stop_after(5))
    assert cut.status == "interrupted" and {r.frames for r in cut.runs} == {160}
    assert all(registry.get(r.run_id).manifest["status"] == "interrupted" for r in cut.runs)
    resumed = resume_group([cut.group_id], registry=registry)
    assert resumed.status == "finished" and [r.run_id for r in resumed.runs] == [r.run_id for r in cut.runs]
    for a, b in zip(whole.runs, resumed.runs, strict=True):
        assert_same_run(registry, a.run_id, b.run_id)
    # a member resumed alone continues as its seed would have
    cut = train_group(spec, [0, 1], registry=registry, should_stop=stop_after(5))
    alone = train(None, registry=registry, resume=cut.runs[1].run_id)
    assert alone.frames == whole.runs[1].frames
    assert_same_run(registry, whole.runs[1].run_id, alone.run_id)
    # the rest of the group resumes by its id without the member that finished alone
    rest = resume_group([cut.group_id], registry=registry)
    assert [r.run_id for r in rest.runs] == [cut.runs[0].run_id]
    assert_same_run(registry, whole.runs[0].run_id, rest.runs[0].run_id)


def test_a_family_without_a_group_learner_trains_its_seeds_one_by_one(tmp_path: Path, monkeypatch) -> None:
    entry = algo_registry.ALGORITHMS["maddpg"]
    monkeypatch.setitem(algo_registry.ALGORITHMS, "maddpg", dataclasses.replace(entry, build_group=None))
    registry = Registry(tmp_path / "registry")
    spec = tiny("maddpg", budget={"steps": 192})
    group = train_group(spec, [0, 4], registry=registry)
    assert not group.batched and group.status == "finished" and [r.seed for r in group.runs] == [0, 4]
    assert all(r.frames == 192 for r in group.runs)


@pytest.mark.parametrize(("text", "seeds"), [("0-4", [0, 1, 2, 3, 4]), ("0,3,7", [0, 3, 7]), ("0-2,9", [0, 1, 2, 9]), ("5", [5])])
def test_seed_lists(text: str, seeds: list[int]) -> None:
    assert parse_seed_list(text) == seeds


@pytest.mark.parametrize("text", ["3-1", "a", "1,1", "0-2,2", "-1", ""])
def test_bad_seed_lists_are_usage_errors(text: str) -> None:
    with pytest.raises(UsageError):
        parse_seed_list(text)


def test_train_seeds_json_lists_every_member_run(tmp_path: Path) -> None:
    runner = CliRunner()
    config = tmp_path / "tiny.yaml"
    config.write_text(json.dumps({**TINY, "budget": {"steps": 192}}))
    registry = tmp_path / "registry"
    result = runner.invoke(app, ["train", "--config", str(config), "--seeds", "0,2", "--registry", str(registry), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["schema_version"] == 1 and payload["batched"] and payload["seeds"] == [0, 2]
    assert payload["status"] == "finished" and [r["seed"] for r in payload["runs"]] == [0, 2]
    listed = json.loads(runner.invoke(app, ["runs", "list", "--registry", str(registry), "--json"]).stdout)["runs"]
    assert sorted(r["run_id"] for r in listed) == sorted(r["run_id"] for r in payload["runs"])
    for flags in (["--seeds", "0-2", "--seed", "1"], ["--seeds", "2-1"], ["--seeds", "0,1", "--resume", "x"]):
        bad = runner.invoke(app, ["train", "--config", str(config), "--registry", str(registry), *flags])
        assert bad.exit_code == 2 and bad.stderr.startswith("Error: --seeds"), bad.output
    missing = runner.invoke(app, ["train", "--registry", str(registry), "--resume", "group-nothing"])
    assert missing.exit_code == 5 and missing.stderr.startswith("Error: group 'group-nothing' not found")


def test_resuming_runs_that_are_not_one_group_is_refused(tmp_path: Path) -> None:
    registry = Registry(tmp_path / "registry")
    a = train(tiny(budget={"steps": 96}), registry=registry)
    b = train(tiny("maddpg", budget={"steps": 96}), registry=registry)
    with pytest.raises(UsageError, match="not one group"):
        resume_group([a.run_id, b.run_id], registry=registry, budget=BudgetSpec(steps=192))
