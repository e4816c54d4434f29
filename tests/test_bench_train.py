"""`bench train`: the loop figures for one seed and a seed group, and an update split into parts that leaves it as it was."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.training.bench import _bench_spec, _prefill, update_split
from ldectl.training.offpolicy import OffPolicyTrainer

pytestmark = pytest.mark.usefixtures("one_thread")

TINY = {
    "scenario": {"name": "tiny", "goal": [8.0, 8.0, 3.0], "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]},
                 "episode": {"t_max": 2.0}},
    "formation": "diamond-9",
    "algorithm": {"kind": "lde-maddpg", "batch_size": 16, "buffer_size": 2000, "actor_hidden": [16], "critic_hidden": [16],
                  "embed_dim": 8, "gat_layers": 1, "gat_heads": 1},
    "training": {"num_envs": 8, "updates_per_step": 2.0},
    "device": "cpu",
}


def test_the_update_split_times_every_part_and_leaves_the_learner_as_it_was() -> None:
    trainer = OffPolicyTrainer(_bench_spec(inline_specs(ExperimentSpec.model_validate(TINY)), None), replay_capacity=64)
    trainer.begin()
    _prefill(trainer)
    batch = trainer.replay.sample(16, trainer.generators["replay"])
    trainer.algo.update(batch)
    before = trainer.algo.state_dict()
    split = update_split(trainer.algo, batch.with_members(), 2, trainer.device)
    assert set(split) == {"encoder", "critics", "actor", "optimiser"} and all(ms > 0 for ms in split.values())
    after = trainer.algo.state_dict()
    for name, tensors in before["modules"].items():
        assert all(torch.equal(v, after["modules"][name][k]) for k, v in tensors.items()), name
    for name, state in before["optimizers"].items():
        for index, entry in state["state"].items():
            assert torch.equal(entry["exp_avg"], after["optimizers"][name]["state"][index]["exp_avg"])
            assert float(entry["step"]) == float(after["optimizers"][name]["state"][index]["step"])


def test_bench_train_reports_a_seed_group_and_the_update_parts(tmp_path: Path) -> None:
    config = tmp_path / "tiny.yaml"
    config.write_text(json.dumps(TINY))
    result = CliRunner().invoke(app, ["bench", "train", "--config", str(config), "--frames", "16", "--updates", "2",
                                      "--per-frames", "16", "--repeats", "1", "--seeds", "2", "--json"])
    assert result.exit_code == 0, result.output
    f = json.loads(result.stdout)
    group = f["seed_group"]
    assert group["seeds"] == 2 and group["frames"] >= 32
    assert group["per_seed_frames_per_s"] == pytest.approx(group["frames_per_s"] / 2)
    assert f["default_ratio"]["seeds"] == 1 and f["threads"] == 1 and f["threads_source"] == "LDECTL_THREADS"
    u = f["update"]
    assert set(u["split_ms"]) == {"encoder", "critics", "actor", "optimiser"}
    assert u["matmul_gflop"] > 0 and u["sgemm_gflop_per_s"] > 0 and u["cpu_ms_per_update"] > 0
    assert u["matmul_gflop_per_s"] == pytest.approx(u["matmul_gflop"] / (u["fastest_update_ms"] / 1000))
