"""Training over formation and scenario mixes: the spec, the draw rules, refusals, logs, exact resume, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.errors import SpecError
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry
from ldectl.training.mixing import Mixture
from ldectl.training.run import train

pytestmark = pytest.mark.usefixtures("one_thread")

TINY_SCENARIO = {
    "name": "tiny",
    "goal": [12.0, 8.0, 3.0],
    "airspace": {"low": [-40.0, -40.0, 0.0], "high": [70.0, 70.0, 20.0]},
    "episode": {"t_max": 3.0},
    "drone": {"action_dims": 2, "v_max": 2.0},
    "spawn": {"spacing": 24.0},
}
TINY_OBSTACLE = {**TINY_SCENARIO, "name": "tiny-rock",
                 "obstacles": [{"position": [50.0, 50.0, 10.0], "radius": 2.0, "motion": {"kind": "static"}}]}
LINE = {"kind": "line", "spacing": 24.0}
TINY_ALGO = {"kind": "lde-maddpg", "batch_size": 32, "buffer_size": 4000, "actor_hidden": [32], "critic_hidden": [32],
             "embed_dim": 16, "gat_layers": 1, "gat_heads": 1}
TINY_TRAINING = {"num_envs": 8, "warmup_steps": 160, "updates_per_step": 1.0, "noise_decay_steps": 1000,
                 "eval_every": 480, "eval_episodes": 4, "checkpoint_every": 560, "log_every": 400,
                 "held_out_formations": [{**LINE, "count": 4, "name": "line-4"}]}


def mixed_spec(steps: int = 1200, **changes: object) -> dict:
    return {
        "scenario": TINY_SCENARIO,
        "formation": {**LINE, "count": 2, "name": "line-2"},
        "formations": {"members": [{"formation": {**LINE, "count": 2, "name": "line-2"}},
                                   {"generate": "line", "counts": [3, 3], "spacing": 24.0}]},
        "scenarios": {"members": [{"scenario": TINY_SCENARIO}, {"scenario": TINY_OBSTACLE}]},
        "algorithm": TINY_ALGO,
        "budget": {"steps": steps},
        "training": TINY_TRAINING,
        "seed": 2,
        **changes,
    }


def _mixture(formations: dict) -> Mixture:
    spec = ExperimentSpec.model_validate({"scenario": TINY_SCENARIO, "formation": {**LINE, "count": 2},
                                          "formations": formations, "algorithm": TINY_ALGO})
    return Mixture(inline_specs(spec))


SEEDS = torch.arange(10_000, 14_000)


def _shares(mixture: Mixture, progress: float) -> np.ndarray:
    picked = mixture.draw(SEEDS, progress)[:, 0].numpy()
    return np.bincount(picked, minlength=len(mixture.formations.specs)) / len(picked)


def test_uniform_weighted_and_curriculum_draws() -> None:
    members = [{"generate": "line", "counts": [2, 2], "spacing": 24.0}, {"generate": "line", "counts": [3, 4], "spacing": 24.0}]
    uniform = _mixture({"members": members})
    assert [f.n_slots for f in uniform.formations.specs] == [2, 3, 4]  # a generated family: one formation per count
    np.testing.assert_allclose(_shares(uniform, 0.0), [1 / 3, 1 / 3, 1 / 3], atol=0.03)

    weighted = _mixture({"draw": "weighted", "members": [{**members[0], "weight": 3.0}, members[1]]})
    np.testing.assert_allclose(_shares(weighted, 0.0), [0.75, 0.125, 0.125], atol=0.03)  # the family shares its weight

    curriculum = _mixture({"draw": "curriculum", "members": [members[0], {**members[1], "from_progress": 0.5}]})
    assert _shares(curriculum, 0.0).tolist() == [1.0, 0.0, 0.0]
    assert _shares(curriculum, 0.49).tolist() == [1.0, 0.0, 0.0]
    np.testing.assert_allclose(_shares(curriculum, 0.5), [0.5, 0.25, 0.25], atol=0.03)  # then by the weights
    # a pure function of the seed and the progress
    assert torch.equal(curriculum.draw(SEEDS, 0.7), curriculum.draw(SEEDS.clone(), 0.7))


@pytest.mark.parametrize(
    "formations,message",
    [
        ({"members": [{"generate": "grid"}]}, "needs `counts"),
        ({"members": [{"generate": "grid", "counts": [9, 80]}]}, "≤ 64"),
        ({"members": [{"generate": "grid", "counts": [9, 25], "formation": "diamond-9"}]}, "either `formation`"),
        ({"members": [{"formation": "diamond-9", "counts": [9, 25]}]}, "go with `generate`"),
        ({"members": [{"formation": "diamond-9", "weight": 2}]}, "only read with draw: weighted"),
        ({"draw": "weighted", "members": [{"formation": "diamond-9", "from_progress": 0.5}]}, "only read with draw: curriculum"),
        ({"draw": "curriculum", "members": [{"formation": "diamond-9", "from_progress": 0.5}]}, "from_progress: 0"),
        ({"members": []}, "at least 1"),
        ({"members": [{"formation": "diamond-9", "wieght": 2}]}, "wieght"),
    ],
)
def test_mix_spec_errors_name_the_field_and_the_fix(formations: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        ExperimentSpec.model_validate({"formations": formations})


def test_a_scenario_mix_must_agree_on_everything_but_obstacles() -> None:
    other = {**TINY_OBSTACLE, "drone": {"action_dims": 2, "v_max": 3.0}}
    spec = ExperimentSpec.model_validate(mixed_spec(scenarios={"members": [{"scenario": TINY_SCENARIO}, {"scenario": other}]}))
    with pytest.raises(SpecError, match="scenarios.members.1.scenario: drone") as caught:
        inline_specs(spec)
    assert "differ only in their obstacles" in str(caught.value)


@pytest.mark.parametrize(
    "algorithm,field",
    [({"kind": "maddpg"}, "algorithm.kind"), ({"kind": "lde-maddpg", "global_critic": "concat"}, "algorithm.global_critic"),
     ({"kind": "mappo"}, "algorithm.kind"), ({"kind": "qmix"}, "algorithm.kind")],
)
def test_learners_that_cannot_take_the_mix_refuse(algorithm: dict, field: str) -> None:
    spec = ExperimentSpec.model_validate(mixed_spec(algorithm=algorithm))
    with pytest.raises(SpecError, match=field):
        inline_specs(spec)


def test_maddpg_takes_a_scenario_mix_of_one_swarm_size() -> None:
    spec = ExperimentSpec.model_validate(mixed_spec(algorithm={"kind": "maddpg"}, formations=None))
    assert inline_specs(spec).scenarios is not None


def _without_clock(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_a_mixed_run_logs_its_draws_and_resumes_exactly(tmp_path: Path) -> None:
    spec = ExperimentSpec.model_validate(mixed_spec())
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)
    records = registry.get(whole.run_id).read_metrics()
    trains = [r for r in records if r["kind"] == "train"]
    assert trains and all(sum(r["formations"].values()) == r["batch_episodes"] for r in trains)
    assert {name for r in trains for name in r["formations"]} == {"line-2", "line-3"}
    assert {name for r in trains for name in r["scenarios"]} == {"tiny", "tiny-rock"}
    held = [r for r in records if r["kind"] == "held_out"]
    assert held and {(r["formation"], r["num_agents"]) for r in held} == {("line-4", 4)}
    assert len(held) == len([r for r in records if r["kind"] == "eval"])

    iterations = {"n": 0}

    def stop() -> bool:
        iterations["n"] += 1
        return iterations["n"] == 77  # frame 616: between checkpoints, episodes in flight

    cut = train(spec, registry=registry, should_stop=stop)
    assert cut.status == "interrupted"
    resumed = train(None, registry=registry, resume=cut.run_id)
    assert resumed.status == "finished"
    a = load_checkpoint(registry.get(whole.run_id).resolve_checkpoint("last"))
    b = load_checkpoint(registry.get(cut.run_id).resolve_checkpoint("last"))
    assert a.tensors.keys() == b.tensors.keys() and "world/choices" in a.tensors
    for key in a.tensors:
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    assert _without_clock(registry.get(whole.run_id).read_metrics()) == _without_clock(registry.get(cut.run_id).read_metrics())


def test_train_config_with_formation_and_scenario_mixes_via_the_cli(tmp_path: Path) -> None:
    config = tmp_path / "mix.yaml"
    config.write_text(json.dumps(mixed_spec(steps=480)))
    result = CliRunner().invoke(app, ["train", "--config", str(config), "--registry", str(tmp_path / "reg"), "--json"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    lines = (Path(payload["run_dir"]) / "metrics.jsonl").read_text().splitlines()
    trains = [r for r in map(json.loads, lines) if r.get("kind") == "train"]
    assert trains and "formations" in trains[0] and "scenarios" in trains[0]

    refused = tmp_path / "refused.yaml"
    refused.write_text(json.dumps(mixed_spec(algorithm={"kind": "maddpg"})))
    result = CliRunner().invoke(app, ["train", "--config", str(refused), "--registry", str(tmp_path / "reg")])
    assert result.exit_code == 3
    assert "Error:" in result.output and "several sizes" in result.output

    grouped = CliRunner().invoke(app, ["train", "--config", str(config), "--seeds", "0-1", "--registry", str(tmp_path / "g")])
    assert grouped.exit_code == 2 and "one seed at a time" in grouped.output
    assert not (tmp_path / "g" / "runs").exists() or not any((tmp_path / "g" / "runs").iterdir())


def test_compare_with_several_formations_is_the_swarm_size_report(tmp_path: Path) -> None:
    args = ["compare", "apf", "straight", "--random", "2", "--formation", "circle-16", "--formation", "diamond-9",
            "--registry", str(tmp_path / "reg")]
    result = CliRunner().invoke(app, [*args, "--json", "--plot", str(tmp_path / "sizes.png")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert [(s["formation"], s["num_agents"]) for s in payload["sizes"]] == [("diamond-9", 9), ("circle-16", 16)]
    assert payload["entries"] == ["apf", "straight"] and payload["episodes"] == 2
    apf = payload["sizes"][1]["compare"]["entries"][0]
    assert apf["entry"] == "apf" and apf["metrics"]["completion_rate"]["mean"] == 1.0
    assert (tmp_path / "sizes.png").stat().st_size > 0
    table = CliRunner().invoke(app, args, catch_exceptions=False)
    assert table.exit_code == 0 and "circle-16" in table.stdout and "timeout" in table.stdout
    refused = CliRunner().invoke(app, ["compare", "apf", "--scenario", "all-paper", "--formation", "diamond-9",
                                       "--formation", "circle-16", "--registry", str(tmp_path / "reg")])
    assert refused.exit_code == 2 and "all-paper" in refused.output
