"""The value-based loop (QMIX, VDN, ROMA): sequences from the replay, learning on a tiny task, checkpoints,
exact resume, and the commands `train`, `eval`, `compare` and `bench train` for these learners.

The tiny task is the trainer tests' (two planar drones, 3 s episodes, 2 m/s) with a velocity set that fits
it, small networks and few frames, so each test takes seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from damage import assert_damaged_run_exits_4
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.errors import SpecError
from ldectl.evaluation.policies import load_policy
from ldectl.evaluation.runner import evaluate
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import TrainOverrides, resolve_experiment
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.registry import Registry
from ldectl.training.run import loop_for, train
from ldectl.training.valuebased import ValueBasedTrainer

TINY_SCENARIO = {
    "name": "tiny",
    "goal": [12.0, 8.0, 3.0],
    "airspace": {"low": [-30.0, -30.0, 0.0], "high": [60.0, 60.0, 20.0]},
    "episode": {"t_max": 3.0},
    "drone": {"action_dims": 2, "v_max": 2.0},
    "spawn": {"spacing": 24.0},
}
TINY_FORMATION = {"kind": "line", "count": 2, "spacing": 24.0}
SMALL = {"actions": {"speeds": [0.5, 2.0]}, "embed_dim": 16, "gat_layers": 1, "gat_heads": 2, "utility_hidden": [32],
         "batch_size": 16, "sequence_length": 4, "buffer_size": 4000, "epsilon_anneal_frames": 800,
         "target_update_interval": 25}
MIXING = {"mixing_embed_dim": 8, "hypernet_embed": 16, "state_embed": 16}
TINY_TRAINING = {"num_envs": 16, "warmup_steps": 256, "updates_per_step": 3.0, "eval_every": 10**9, "eval_episodes": 8,
                 "checkpoint_every": 10**9, "log_every": 400}

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


def algorithm(kind: str, **changes: object) -> dict:
    return {"kind": kind, **SMALL, **(MIXING if kind != "vdn" else {}), **changes}


def tiny_spec(kind: str = "qmix", steps: int = 1600, algo: dict | None = None, **training: object) -> ExperimentSpec:
    return ExperimentSpec.model_validate({
        "scenario": TINY_SCENARIO, "formation": TINY_FORMATION, "algorithm": algo or algorithm(kind),
        "budget": {"steps": steps}, "training": {**TINY_TRAINING, **training}, "seed": 3, "device": "cpu",
    })


# -- the loop ----------------------------------------------------------------------


def test_the_registry_sends_the_value_learners_to_the_value_based_loop_and_algo_gives_their_defaults():
    assert loop_for(tiny_spec("roma")) is ValueBasedTrainer
    spec = resolve_experiment(None, TrainOverrides(algo="qmix"))
    assert spec.algorithm.kind == "qmix"
    assert spec.algorithm.gamma == type(spec.algorithm)().gamma  # not LDE-MADDPG's γ carried over
    assert spec.algorithm.batch_size == type(spec.algorithm)().batch_size


def test_sequences_are_consecutive_steps_of_one_environment():
    trainer = ValueBasedTrainer(tiny_spec(algo=algorithm("qmix", buffer_size=200)))
    trainer.begin()
    for _ in range(20):  # 320 transitions through a ring of 200: the window has wrapped
        trainer.iteration()
    batch = trainer.sample_batch()
    s, length = batch.num_sequences, batch.sequence_length
    assert (s, length) == (4, 4)
    obs, nxt = batch.obs.self_features.view(s, length, 2, -1), batch.next_obs.self_features.view(s, length, 2, -1)
    state, next_state = batch.state.drones.view(s, length, 2, -1), batch.next_state.drones.view(s, length, 2, -1)
    went_on = ~batch.ended.view(s, length)[:, :-1]
    # within an episode, each step's next observation and state are the following step's own
    assert went_on.any()
    assert torch.equal(nxt[:, :-1][went_on], obs[:, 1:][went_on])
    assert torch.equal(next_state[:, :-1][went_on], state[:, 1:][went_on])
    assert ((state[..., 12] * trainer.world.max_steps).round() >= 0).all()
    # the elapsed time grows by one step along a sequence unless an episode ends
    steps = (state[..., 0, 12] * trainer.world.max_steps).round()
    assert torch.equal((steps[:, 1:] - steps[:, :-1])[went_on], torch.ones(int(went_on.sum())))
    previous = batch.previous_actions.view(s, length, 2)
    assert torch.equal(previous[:, 1:][went_on], batch.actions.view(s, length, 2)[:, :-1][went_on])


def test_a_velocity_set_that_cannot_stop_in_the_arrival_ball_is_a_spec_error():
    spec = tiny_spec(algo=algorithm("qmix", actions={"speeds": [2.0]}))  # 2 m/s steps end up to 0.14 m from the slot
    tight = spec.model_dump(mode="json") | {"scenario": {**TINY_SCENARIO, "reward": {"arrival_radius": 0.1}}}
    with pytest.raises(SpecError, match="arrival radius 0.1"):
        ValueBasedTrainer(ExperimentSpec.model_validate(tight))
    ValueBasedTrainer(spec)  # fits the 0.3 m ball


# one seed per learner where the untrained policy does not already fly the best lattice direction by chance
# (on this task a few hundred updates either find it or settle on a neighbouring one; see docs/value-based.md)
@pytest.mark.parametrize(("kind", "seed"), [("qmix", 3), ("vdn", 3), ("roma", 5)])
def test_a_short_run_beats_the_untrained_policy_on_the_same_seeds(kind, seed):
    spec = tiny_spec(kind, steps=1200).model_copy(update={"seed": seed})
    trainer = ValueBasedTrainer(spec)
    trainer.begin()

    def score(policy):
        result = evaluate(policy, trainer.scenario, trainer.formation, 16, 5000)
        return result.metrics["formation_error_m"]["mean"], result.metrics["episode_reward"]["mean"]

    error_before, reward_before = score(trainer.algo.policy)
    assert trainer.train() == "finished"
    error_after, reward_after = score(trainer.algo.policy)
    assert error_after < 0.6 * error_before, (error_before, error_after)
    assert reward_after > reward_before
    records = {r["kind"] for r in trainer.records}
    assert {"train", "update", "eval"} <= records
    assert trainer.records[-1]["kind"] == "eval"
    assert any("epsilon" in r for r in trainer.records if r["kind"] == "train")


# -- checkpoints and resume ----------------------------------------------------------


def test_checkpoint_round_trip_restores_the_whole_loop(tmp_path):
    registry = Registry(tmp_path / "reg")
    result = train(tiny_spec("roma", steps=800, checkpoint_every=400, keep_replay=True), registry=registry)
    run = registry.get(result.run_id)
    checkpoint = load_checkpoint(run.resolve_checkpoint("last"))
    assert checkpoint.attrs["step"] == 800 and checkpoint.attrs["algo"] == "roma"
    fresh = ValueBasedTrainer(tiny_spec("roma", steps=800), run=run)
    fresh.load_state(checkpoint)
    tensors, blobs = fresh.state_tensors()
    for key, value in tensors.items():
        assert torch.equal(value.cpu(), checkpoint.tensors[key]), key
    assert len(fresh.replay) == 800
    policy, spec, _ = load_policy(run.resolve_checkpoint("best"))
    assert spec.algorithm.kind == "roma"
    assert policy(fresh.world.observe()).shape == (16, 2, 2)


def _without_clock(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


@pytest.mark.parametrize("kind", ["qmix", "roma"])
def test_resume_after_an_interrupt_matches_an_uninterrupted_run(tmp_path, kind):
    # a small ring, so the resumed run also restores a wrapped window
    spec = tiny_spec(kind, steps=960, eval_every=480, checkpoint_every=560, algo=algorithm(kind, buffer_size=700))
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)
    iterations = {"n": 0}

    def stop_mid_episode():
        iterations["n"] += 1
        return iterations["n"] == 47  # frame 752: between checkpoints, episodes in flight

    cut = train(spec, registry=registry, should_stop=stop_mid_episode)
    assert (cut.status, cut.frames) == ("interrupted", 752)
    resumed = train(None, registry=registry, resume=cut.run_id)
    assert (resumed.status, resumed.frames) == ("finished", 960)
    a = load_checkpoint(registry.get(whole.run_id).resolve_checkpoint("last"))
    b = load_checkpoint(registry.get(resumed.run_id).resolve_checkpoint("last"))
    assert a.tensors.keys() == b.tensors.keys()
    for key in a.tensors:  # networks, targets, Adam, RNG streams, previous actions, world history
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    assert _without_clock(registry.get(whole.run_id).read_metrics()) == _without_clock(registry.get(cut.run_id).read_metrics())
    longer = train(None, registry=registry, resume=cut.run_id, budget=BudgetSpec(steps=1120))
    assert longer.frames == 1120


# -- the commands ------------------------------------------------------------------------


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def config(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.yaml"
    tiny = tiny_spec(kind, steps=192, eval_every=96).model_dump(mode="json")
    # 3-D drones at 10 m/s fly the default velocity set; the default spawn grid fits 12 drones
    tiny["scenario"] = {**TINY_SCENARIO, "drone": {"action_dims": 3, "v_max": 10.0}, "spawn": {}}
    tiny["algorithm"]["actions"] = {}
    tiny["training"] |= {"num_envs": 8, "warmup_steps": 48, "updates_per_step": 0.5, "eval_episodes": 4}
    path.write_text(json.dumps(tiny))
    return path


@pytest.mark.parametrize("kind", ["qmix", "vdn", "roma"])
def test_train_eval_and_compare_through_the_commands(tmp_path, kind):
    registry = str(tmp_path / "registry")
    trained = invoke("train", "--config", str(config(tmp_path, kind)), "--registry", registry, "--json")
    assert trained.exit_code == 0, trained.output
    payload = json.loads(trained.stdout)
    assert (payload["algo"], payload["status"], payload["frames"]) == (kind, "finished", 192)
    run_id = payload["run_id"]
    randoms = invoke("eval", run_id, "--random", "3", "--registry", registry, "--json")
    assert randoms.exit_code == 0, randoms.output
    assert json.loads(randoms.stdout)["episodes"] == 3
    twelve = invoke("eval", run_id, "--formation", "rectangle-12", "--episodes", "2", "--registry", registry, "--json")
    assert twelve.exit_code == 0, twelve.output
    assert json.loads(twelve.stdout)["formation"] == "rectangle-12"  # trained on 2 drones, flies 12
    compared = invoke("compare", run_id, "straight", "--scenario", "s1", "--formation", "diamond-9", "--episodes", "2",
                      "--registry", registry, "--json")
    assert compared.exit_code == 0, compared.output
    assert run_id in compared.stdout and "straight" in compared.stdout


def test_a_damaged_checkpoint_exits_4_for_eval_and_resume(tmp_path):
    registry = str(tmp_path / "registry")
    payload = json.loads(invoke("train", "--config", str(config(tmp_path, "qmix")), "--registry", registry, "--json").stdout)
    assert_damaged_run_exits_4(invoke, registry, payload["run_id"], resume_steps=240)


def test_bench_train_times_a_value_learner(tmp_path):
    result = invoke("bench", "train", "--config", str(config(tmp_path, "vdn")), "--frames", "16", "--updates", "2",
                    "--per-frames", "16", "--repeats", "1", "--json")
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    assert figures["algo"] == "vdn" and figures["default_ratio"]["frames"] >= 16
    assert figures["update"]["update_ms"] > 0


def test_extending_a_finished_run_refills_an_empty_replay(tmp_path):
    registry = Registry(tmp_path / "reg")
    done = train(tiny_spec("qmix", steps=480, checkpoint_every=480), registry=registry)
    run = registry.get(done.run_id)
    assert not list((run.dir / "replay").glob("seg_*.h5"))  # a finished run keeps no replay by default
    more = train(None, registry=registry, resume=done.run_id, budget=BudgetSpec(steps=960))
    assert (more.status, more.frames) == ("finished", 960)
    assert more.warnings and "refilled" in more.warnings[0]
    assert registry.get(done.run_id).manifest["resume_notes"][0]["kind"] == "replay-refilled"
