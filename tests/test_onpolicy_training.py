"""The on-policy loop: rollouts with truncations kept, learning on a tiny task, checkpoints, exact resume,
and the commands (`train`, `eval`, `compare`, `bench train`) for every on-policy learner.

Runs use the tiny inline task of the off-policy tests (two drones 24 m apart,
no obstacles, 3 s episodes) with small networks, so each test takes seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from damage import assert_damaged_run_exits_4, damage
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.errors import SpecError
from ldectl.evaluation.policies import load_policy
from ldectl.evaluation.runner import evaluate
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.onpolicy import MappoSpec
from ldectl.specs.resolve import TrainOverrides, resolve_experiment
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry
from ldectl.training.bench import bench_train
from ldectl.training.onpolicy import OnPolicyTrainer
from ldectl.training.run import train

TINY_SCENARIO = {
    "name": "tiny",
    "goal": [12.0, 8.0, 3.0],
    "airspace": {"low": [-30.0, -30.0, 0.0], "high": [60.0, 60.0, 20.0]},
    "episode": {"t_max": 3.0},
    "drone": {"action_dims": 2, "v_max": 2.0},
    "spawn": {"spacing": 24.0},
}
TINY_FORMATION = {"kind": "line", "count": 2, "spacing": 24.0}
SMALL = {"embed_dim": 16, "actor_hidden": [32, 32], "critic_hidden": [32, 32], "encoder": "mlp", "gat_layers": 1,
         "gat_heads": 2, "rollout_steps": 15, "minibatches": 2}
TINY_ALGOS = {
    # learning rates 4x the reference (5e-4) so that a dozen rollouts move the policy well clear of its start
    "mappo": {**SMALL, "kind": "mappo", "epochs": 4, "lr_actor": 2e-3, "lr_critic": 2e-3},
    "ippo": {**SMALL, "kind": "ippo", "epochs": 2, "encoder": "gat"},
    "tarmac": {**SMALL, "kind": "tarmac", "epochs": 2},
    # faster than PM's schedule so that a few thousand frames show learning (slow speeds for the 2 m/s drones)
    "coma": {**SMALL, "kind": "coma", "actions": {"speeds": [0.5, 2.0]}, "epsilon_anneal_frames": 3000,
             "lr_actor": 3e-3, "lr_critic": 3e-3, "target_update_interval": 10},
}
TINY_TRAINING = {"num_envs": 16, "eval_every": 10**9, "eval_episodes": 8, "checkpoint_every": 10**9, "log_every": 400}

pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_spec(kind: str, steps: int = 960, algorithm: dict | None = None, **training: object) -> ExperimentSpec:
    return ExperimentSpec.model_validate({
        "scenario": TINY_SCENARIO, "formation": TINY_FORMATION, "algorithm": {**TINY_ALGOS[kind], **(algorithm or {})},
        "budget": {"steps": steps}, "training": {**TINY_TRAINING, **training}, "seed": 3, "device": "cpu",
    })


# -- collection ----------------------------------------------------------------


def spy_on_steps(trainer: OnPolicyTrainer) -> list:
    """The world's step results from now on, in order."""
    results = []
    step = trainer.world.step

    def spy(actions):
        results.append(step(actions))
        return results[-1]

    trainer.world.step = spy
    return results


@pytest.mark.parametrize("stagger", [False, True])
def test_a_rollout_keeps_where_each_truncated_episode_ended_not_its_reset(stagger):
    trainer = OnPolicyTrainer(tiny_spec("mappo", algorithm={"rollout_steps": 35, "stagger_starts": stagger}))
    trainer.begin()
    b, max_steps = trainer.world.num_envs, trainer.world.max_steps  # 30-step episodes end inside the rollout
    lag = torch.arange(b) * max_steps // b if stagger else torch.zeros(b, dtype=torch.int64)
    assert torch.equal(trainer.world.step_count.cpu(), lag)  # staggered: slot k is lag_k steps into its episode
    results = spy_on_steps(trainer)
    rollout = trainer.collect()
    assert rollout.steps == 35 and rollout.obs.batch_shape == (35 * b, 2)
    truncated = rollout.done & ~rollout.terminated
    first = (max_steps - 1 - lag).tolist()  # the step of the rollout each slot's first episode hits T_max
    ends = sorted([t, k] for k, t0 in enumerate(first) for t in range(t0, 35, max_steps))  # and its next ones
    assert truncated.nonzero().tolist() == ends
    assert rollout.final_index.tolist() == [t * b + k for t, k in truncated.nonzero().tolist()]
    for row, (t, k) in zip(rollout.final_obs.self_features, truncated.nonzero().tolist(), strict=True):
        assert torch.equal(row, results[t].obs.self_features[k])  # the state it ended in
        assert not torch.allclose(row, rollout.obs.self_features[(t + 1) * b + k])  # not its reset, the next row
    assert rollout.data["sample"].shape == (35, b, 2, 2)
    torch.testing.assert_close(rollout.last_obs.self_features, trainer.world.observe().self_features)


def test_a_velocity_set_faster_than_the_drones_is_a_spec_error():
    with pytest.raises(SpecError, match="v_max"):
        OnPolicyTrainer(tiny_spec("coma", algorithm={"actions": {"speeds": [0.5, 5.0]}}))


# -- learning ------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "steps"), [("mappo", 2880), ("coma", 9600)])
def test_a_short_run_beats_the_untrained_policy_on_the_same_seeds(kind, steps):
    trainer = OnPolicyTrainer(tiny_spec(kind, steps=steps))
    trainer.begin()

    def error(policy):
        return evaluate(policy, trainer.scenario, trainer.formation, 16, 5000).metrics["formation_error_m"]["mean"]

    before = error(trainer.algo.policy)
    assert trainer.train() == "finished"
    after = error(trainer.algo.policy)
    assert after < 0.7 * before, (before, after)
    kinds = {r["kind"] for r in trainer.records}
    assert {"train", "update", "eval"} <= kinds
    update = next(r for r in trainer.records if r["kind"] == "update")
    assert ("action_std" if kind == "mappo" else "epsilon") in update


# -- checkpoints and resume ----------------------------------------------------


def _without_clock(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


@pytest.mark.parametrize("kind", ["mappo", "tarmac", "coma"])
def test_resume_after_an_interrupt_matches_an_uninterrupted_run(tmp_path, kind):
    spec = tiny_spec(kind, steps=1440, eval_every=480, checkpoint_every=720)  # 6 rollouts of 240 frames
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)
    calls = {"n": 0}

    def stop_after_two():
        calls["n"] += 1
        return calls["n"] == 2  # frame 480: between checkpoints, episodes in flight

    cut = train(spec, registry=registry, should_stop=stop_after_two)
    assert (cut.status, cut.frames) == ("interrupted", 480)
    resumed = train(None, registry=registry, resume=cut.run_id)
    assert (resumed.status, resumed.frames) == ("finished", 1440)
    a = load_checkpoint(registry.get(whole.run_id).resolve_checkpoint("last"))
    b = load_checkpoint(registry.get(resumed.run_id).resolve_checkpoint("last"))
    assert a.tensors.keys() == b.tensors.keys()
    for key in a.tensors:  # networks, Adam moments, normaliser moments, RNG states, world history: bit for bit
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    assert _without_clock(registry.get(whole.run_id).read_metrics()) == _without_clock(registry.get(cut.run_id).read_metrics())


def test_checkpoint_round_trip_restores_the_trainer_and_the_policy_flies_another_n(tmp_path):
    registry = Registry(tmp_path / "reg")
    result = train(tiny_spec("tarmac", steps=480), registry=registry)
    run = registry.get(result.run_id)
    checkpoint = load_checkpoint(run.resolve_checkpoint("last"))
    assert checkpoint.attrs["step"] == 480 and checkpoint.attrs["algo"] == "tarmac"
    fresh = OnPolicyTrainer(tiny_spec("tarmac", steps=480), run=run)
    fresh.load_state(checkpoint)
    tensors, blobs = fresh.state_tensors()
    for key, value in tensors.items():
        assert torch.equal(value.cpu(), checkpoint.tensors[key]), key
    assert blobs["trainer"]["updates"] == checkpoint.json_blobs["trainer"]["updates"] == 2 * 2 * 2  # rollouts·epochs·minibatches
    policy, spec, _ = load_policy(run.resolve_checkpoint("best"))
    assert spec.algorithm.kind == "tarmac"
    obs = fresh.world.observe()
    many = obs.map(lambda x: torch.cat([x, x, x], dim=1))  # six drones per environment
    with torch.no_grad():
        assert policy(many).shape == (16, 6, 2)


# -- specs ---------------------------------------------------------------------


def test_algo_flag_from_the_default_experiment_gives_the_learners_own_defaults(tmp_path):
    spec = resolve_experiment(None, TrainOverrides(algo="mappo"))
    assert spec.algorithm == MappoSpec()  # not LDE-MADDPG's γ 0.95 or its 256-128 actor
    config = tmp_path / "exp.yaml"
    config.write_text("algorithm: {kind: lde-maddpg, gamma: 0.9, embed_dim: 32, beta: 0.5}\n")
    switched = resolve_experiment(config, TrainOverrides(algo="coma")).algorithm
    assert (switched.kind, switched.gamma, switched.embed_dim) == ("coma", 0.9, 32)  # what the config set travels


# -- commands ------------------------------------------------------------------

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


TINY_3D = {"name": "tiny-3d", "goal": [8.0, 8.0, 3.0], "episode": {"t_max": 2.0},
           "airspace": {"low": [-20.0, -20.0, 0.0], "high": [30.0, 30.0, 20.0]}}


def config_file(tmp_path: Path, kind: str, steps: int) -> Path:
    """A 3-D tiny task (its scenario in a file beside the config) on a shipped formation, so the run also flies the
    shipped random scenarios and other formations."""
    (tmp_path / "tiny-3d.yaml").write_text(json.dumps(TINY_3D))
    path = tmp_path / f"{kind}.yaml"
    spec = tiny_spec(kind, steps=steps).model_dump(mode="json")
    spec["scenario"], spec["formation"] = "tiny-3d.yaml", "diamond-9"
    spec["algorithm"].pop("actions", None)  # the default velocity set fits these 10 m/s drones
    spec["training"]["eval_episodes"] = 2
    path.write_text(json.dumps(spec))
    return path


def train_json(tmp_path: Path, registry: str, kind: str, steps: int = 240) -> dict:
    result = invoke("train", "--config", str(config_file(tmp_path, kind, steps)), "--registry", registry, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def eval_json(run_id: str, registry: str, *extra: str) -> dict:
    result = invoke("eval", run_id, *extra, "--registry", registry, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.parametrize("kind", ["mappo", "ippo", "tarmac", "coma"])
def test_every_on_policy_learner_trains_flies_another_swarm_and_resumes_from_the_command_line(tmp_path, kind):
    registry = str(tmp_path / "registry")
    payload = train_json(tmp_path, registry, kind)
    assert (payload["schema_version"], payload["algo"], payload["frames"]) == (1, kind, 240)
    run_id = payload["run_id"]
    other = eval_json(run_id, registry, "--formation", "rectangle-12", "--episodes", "2")
    assert (other["formation"], other["scenario"]) == ("rectangle-12", "tiny-3d")
    resumed = invoke("train", "--resume", run_id, "--steps", "480", "--registry", registry, "--json")
    assert resumed.exit_code == 0, resumed.output
    assert json.loads(resumed.stdout)["frames"] == 480


def test_an_on_policy_run_flies_random_scenarios_and_compares_beside_a_controller(tmp_path):
    registry = str(tmp_path / "registry")
    run_id = train_json(tmp_path, registry, "coma")["run_id"]
    random = eval_json(run_id, registry, "--random", "2")
    assert (random["scenario"], random["episodes"]) == ("random", 2)
    compared = invoke("compare", run_id, "straight", "--scenario", str(tmp_path / "tiny-3d.yaml"), "--episodes", "2",
                      "--registry", registry, "--json")
    assert compared.exit_code == 0, compared.output
    assert run_id in compared.stdout and "straight" in compared.stdout

    best = Registry(registry).get(run_id).resolve_checkpoint("best")
    damage(best)
    damaged = invoke("eval", run_id, "--episodes", "2", "--registry", registry)
    assert damaged.exit_code == 4 and damaged.stderr.startswith("Error: ")


def test_bench_train_times_the_on_policy_loop_and_one_rollout_update():
    figures = bench_train(tiny_spec("mappo"), frames=240, update_repeats=1)
    assert figures["loop"] == "on-policy" and figures["rollout_steps"] == 15
    assert figures["default_ratio"]["frames"] >= 240 and figures["default_ratio"]["frames_per_s"] > 0
    assert figures["collect"]["frames"] == 15 * 16
    assert figures["update"]["gradient_steps"] == 4 * 2  # epochs × minibatches


def test_the_paper_preset_is_refused_for_learners_the_paper_gives_no_hyperparameters_for():
    result = invoke("train", "--algo", "mappo", "--preset", "paper", "--steps", "10")
    assert result.exit_code == 2 and result.stderr.startswith("Error: --preset paper with --algo mappo")


def test_a_damaged_checkpoint_exits_4_for_eval_and_resume(tmp_path):
    registry = str(tmp_path / "registry")
    payload = train_json(tmp_path, registry, "mappo")
    assert_damaged_run_exits_4(invoke, registry, payload["run_id"], resume_steps=480)
