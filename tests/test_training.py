"""The trainer: exploration, learning on a tiny task, checkpoints, exact resume, shared registries.

Every run here uses a tiny inline task (two drones, no obstacles, 3 s
episodes, small networks) so the whole file takes seconds, not minutes.
Results are bit-for-bit reproducible on one machine (fixed seeds, one thread).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys

import h5py
import pytest
import torch

from ldectl.evaluation.policies import load_policy
from ldectl.evaluation.runner import evaluate
from ldectl.specs.experiment import BudgetSpec, ExperimentSpec
from ldectl.specs.resolve import TrainOverrides, resolve_experiment
from ldectl.specs.scenario import DroneSpec
from ldectl.store.checkpoint import load_checkpoint
from ldectl.store.metrics_log import effective_records
from ldectl.store.registry import Registry
from ldectl.training.exploration import NoiseSchedule, uniform_actions
from ldectl.training.offpolicy import OffPolicyTrainer as Trainer
from ldectl.training.run import train

TINY_SCENARIO = {
    "name": "tiny",
    "goal": [12.0, 8.0, 3.0],
    "airspace": {"low": [-30.0, -30.0, 0.0], "high": [60.0, 60.0, 20.0]},
    "episode": {"t_max": 3.0},
    # 2 m/s for 3 s barely reaches the slot ~7 m away: the best policy flies straight at it at full speed,
    # so learning shows as a steady drop of the final distance, with no stopping to learn
    "drone": {"action_dims": 2, "v_max": 2.0},
    # the two drones start and end 24 m apart, beyond each other's 10 m sensing radius: with neighbours
    # in view the learners of this commit oscillate on this task (see the training notes)
    "spawn": {"spacing": 24.0},
}
TINY_FORMATION = {"kind": "line", "count": 2, "spacing": 24.0}
# lr_actor 1e-3 (paper: 1e-4) so that ~170 updates move the policy well clear of its start
TINY_ALGO = {"kind": "lde-maddpg", "batch_size": 64, "buffer_size": 4000, "actor_hidden": [64, 64], "lr_actor": 1e-3,
             "critic_hidden": [64, 64], "embed_dim": 32, "gat_layers": 1, "gat_heads": 2}
TINY_TRAINING = {"num_envs": 16, "warmup_steps": 256, "updates_per_step": 2.0, "noise_start": 0.3, "noise_end": 0.1,
                 "noise_decay_steps": 1500, "eval_every": 10**9, "eval_episodes": 8, "checkpoint_every": 10**9, "log_every": 400}


def tiny_spec(steps: int = 2000, **training: object) -> ExperimentSpec:
    return ExperimentSpec.model_validate({
        "scenario": TINY_SCENARIO,
        "formation": TINY_FORMATION,
        "algorithm": TINY_ALGO,
        "budget": {"steps": steps},
        "training": {**TINY_TRAINING, **training},
        "seed": 3,
        "device": "cpu",
    })


pytestmark = pytest.mark.usefixtures("one_thread")


# -- exploration ---------------------------------------------------------------


def test_noise_decays_linearly_then_holds():
    schedule = NoiseSchedule(start=0.3, end=0.05, decay_frames=1000)
    assert schedule.std(0) == pytest.approx(0.3)
    assert schedule.std(500) == pytest.approx(0.175)
    assert schedule.std(1000) == pytest.approx(0.05)
    assert schedule.std(10**6) == pytest.approx(0.05)


@pytest.mark.parametrize("space", ["ball", "box"])
def test_uniform_actions_fill_the_action_space(space):
    drone = DroneSpec(action_space=space, action_dims=3)
    actions = uniform_actions((256, 5), drone, torch.Generator().manual_seed(0), "cpu")
    assert actions.shape == (256, 5, 3)
    if space == "ball":
        speed = actions.norm(dim=-1)
        assert float(speed.max()) <= drone.v_max + 1e-5
        assert float(speed.mean()) > 0.6 * drone.v_max  # uniform in a ball: mean radius 3/4 v_max
    else:
        assert float(actions.min()) >= drone.v_min and float(actions.max()) <= drone.v_max


# -- specs ---------------------------------------------------------------------


def test_flags_override_the_config_and_preset_paper_is_table_2(tmp_path):
    config = tmp_path / "exp.yaml"
    config.write_text("scenario: s1\nseed: 4\nbudget: {steps: 1000}\n")
    spec = resolve_experiment(config, TrainOverrides(seed=9, algo="maddpg", preset="paper"))
    assert (spec.scenario.name, spec.seed, spec.algorithm.kind) == ("s1", 9, "maddpg")
    a = spec.algorithm
    assert (a.batch_size, a.gamma, a.tau, a.lr_actor, a.lr_critic, a.buffer_size) == (512, 0.95, 0.01, 1e-4, 1e-3, 1_000_000)
    assert spec.budget == BudgetSpec(episodes=200)
    assert resolve_experiment(config, TrainOverrides(preset="paper", steps=500)).budget == BudgetSpec(steps=500)


def test_preset_paper_switches_off_every_departure_of_ours(tmp_path):
    default = resolve_experiment(None, TrainOverrides())
    a = default.algorithm
    assert (a.local_reward, a.global_critic, a.target_noise > 0, bool(a.critic_lookahead)) == ("own", "set", True, True)
    paper = resolve_experiment(None, TrainOverrides(preset="paper")).algorithm
    assert (paper.local_reward, paper.global_critic, paper.own_velocity) == ("shared", "concat", True)
    assert (paper.shaping.far_gain, paper.shaping.near_gain, paper.target_noise, paper.critic_lookahead) == (0.0, 0.0, 0.0, [])
    assert (paper.action_penalty, paper.max_grad_norm) == (0.0, None)
    training = resolve_experiment(None, TrainOverrides(preset="paper")).training
    assert (training.num_envs, training.updates_per_step, training.random_action_prob) == (1, 1.0, 0.0)
    gat = resolve_experiment(None, TrainOverrides(algo="gat-maddpg", preset="paper")).algorithm
    assert (gat.kind, gat.beta, gat.lam, gat.global_critic) == ("gat-maddpg", 0.0, 0.0, "concat")


def test_eval_seeds_never_reach_training_seeds():
    with pytest.raises(ValueError, match="train_seed_offset"):
        ExperimentSpec.model_validate({"training": {"eval_seed": 2**40 - 4, "eval_episodes": 8}})
    trainer = Trainer(tiny_spec())
    trainer.begin()
    seeds = trainer.world.seeds
    t = trainer.spec.training
    assert int(seeds.min()) == t.train_seed_offset + 3 * 2**32
    assert int(seeds.min()) >= t.eval_seed + t.eval_episodes


# -- learning ------------------------------------------------------------------


def test_a_short_run_beats_the_untrained_policy_on_the_same_seeds():
    spec = tiny_spec(steps=1600)
    trainer = Trainer(spec)
    trainer.begin()

    def score(policy):
        result = evaluate(policy, trainer.scenario, trainer.formation, 16, 5000)
        return result.metrics["formation_error_m"]["mean"], result.metrics["episode_reward"]["mean"]

    error_before, reward_before = score(trainer.algo.policy)
    assert trainer.train() == "finished"
    error_after, reward_after = score(trainer.algo.policy)
    assert error_after < 0.6 * error_before, (error_before, error_after)
    assert reward_after > reward_before
    kinds = {r["kind"] for r in trainer.records}
    assert {"train", "update", "eval"} <= kinds  # the closing eval runs even with eval_every out of reach


@pytest.mark.parametrize("local_reward", ["own", "shared"])
def test_the_replay_holds_the_reward_the_local_critic_is_told_to_learn_from(local_reward):
    spec = tiny_spec().model_copy(deep=True)
    spec.algorithm.local_reward = local_reward
    trainer = Trainer(spec)
    trainer.begin()
    trainer.iteration()
    stored = trainer.replay._data["rewards"][: trainer.world.num_envs]
    team = trainer.replay._data["team_reward"][: trainer.world.num_envs]
    torch.testing.assert_close(stored.mean(-1), team)  # either way the drones' mean is the team reward
    spread = (stored[:, 0] - stored[:, 1]).abs().max().item()
    # the two drones start at different distances from their slots: only their own shares tell them apart
    # (no other term is active at spawn: no obstacle, no neighbour within d_safe, nobody on a slot)
    assert (spread > 1e-3) == (local_reward == "own"), spread


# -- checkpoints and resume ----------------------------------------------------


def test_checkpoint_round_trip_restores_the_whole_trainer(tmp_path):
    registry = Registry(tmp_path / "reg")
    result = train(tiny_spec(steps=800, checkpoint_every=400, keep_replay=True), registry=registry)
    run = registry.get(result.run_id)
    checkpoint = load_checkpoint(run.resolve_checkpoint("last"))
    assert checkpoint.attrs["format"] == "ldectl.checkpoint" and checkpoint.attrs["step"] == 800

    fresh = Trainer(tiny_spec(steps=800), run=run)
    fresh.load_state(checkpoint)
    tensors, blobs = fresh.state_tensors()
    for key, value in tensors.items():
        assert torch.equal(value.cpu(), checkpoint.tensors[key]), key
    saved = {k: v for k, v in checkpoint.json_blobs["trainer"].items() if k != "wall_s"}
    assert {k: v for k, v in blobs["trainer"].items() if k != "wall_s"} == saved
    assert len(fresh.replay) == 800

    policy, spec, _ = load_policy(run.resolve_checkpoint("best"))
    assert spec.formation.n_slots == 2
    obs = fresh.world.observe()
    assert policy(obs).shape == (16, 2, 2)


def _without_clock(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_resume_after_an_interrupt_matches_an_uninterrupted_run(tmp_path):
    # a small replay buffer, so the resumed run also has to restore a wrapped ring
    spec = tiny_spec(steps=1600, eval_every=480, checkpoint_every=560).model_copy(
        update={"algorithm": tiny_spec().algorithm.model_copy(update={"buffer_size": 700})}
    )
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)

    iterations = {"n": 0}

    def stop_mid_episode():
        iterations["n"] += 1
        return iterations["n"] == 47  # frame 752: between checkpoints, episodes in flight

    cut = train(spec, registry=registry, should_stop=stop_mid_episode)
    assert (cut.status, cut.frames) == ("interrupted", 752)
    assert registry.get(cut.run_id).manifest["status"] == "interrupted"
    resumed = train(None, registry=registry, resume=cut.run_id)
    assert (resumed.status, resumed.frames) == ("finished", 1600)

    a = load_checkpoint(registry.get(whole.run_id).resolve_checkpoint("last"))
    b = load_checkpoint(registry.get(resumed.run_id).resolve_checkpoint("last"))
    assert a.tensors.keys() == b.tensors.keys()
    for key in a.tensors:  # networks, targets, Adam moments, RNG states, world history: bit for bit
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    assert _without_clock(registry.get(whole.run_id).read_metrics()) == _without_clock(registry.get(cut.run_id).read_metrics())
    assert resumed.best_score == whole.best_score

    # a --steps given on resume is the new total
    longer = train(None, registry=registry, resume=cut.run_id, budget=BudgetSpec(steps=1920))
    assert longer.frames == 1920


def test_a_run_stopped_right_after_a_new_best_resumes_with_the_same_evals_and_checkpoints(tmp_path, monkeypatch):
    """The stop comes at frame 480, whose held-out evaluation is the first (so a new best) and writes the checkpoint
    the run resumes from. That checkpoint must already hold the next evaluation and checkpoint frames: a resumed run
    evaluates and checkpoints at exactly the frames of an uninterrupted one (not once more, right after the resume)."""
    import ldectl.training.lifecycle as lifecycle

    written: list[int] = []
    save = lifecycle.save_checkpoint

    def recording_save(path, **kwargs):
        written.append(kwargs["attrs"]["step"])
        return save(path, **kwargs)

    monkeypatch.setattr(lifecycle, "save_checkpoint", recording_save)
    spec = tiny_spec(steps=1440, eval_every=480, checkpoint_every=480)
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)
    whole_checkpoints, written[:] = list(written), []

    iterations = {"n": 0}

    def stop_at_the_first_eval():
        iterations["n"] += 1
        return iterations["n"] == 30  # 30 batched steps of 16 environments: frame 480

    cut = train(spec, registry=registry, should_stop=stop_at_the_first_eval)
    assert (cut.status, cut.frames, written) == ("interrupted", 480, [480])
    resumed = train(None, registry=registry, resume=cut.run_id)
    assert resumed.status == "finished"

    def evals(run_id):
        return [r["frames"] for r in registry.get(run_id).read_metrics() if r["kind"] == "eval"]

    assert whole_checkpoints == [480, 960, 1440]
    assert written == whole_checkpoints
    assert evals(cut.run_id) == evals(whole.run_id) == [480, 960, 1440]
    assert _without_clock(registry.get(cut.run_id).read_metrics()) == _without_clock(registry.get(whole.run_id).read_metrics())
    assert resumed.best_score == whole.best_score and resumed.best_step == whole.best_step


def test_many_processes_can_train_into_one_registry(tmp_path):
    config = tmp_path / "tiny.yaml"
    spec = tiny_spec(steps=160, warmup_steps=64).model_dump(mode="json")
    config.write_text(json.dumps(spec))  # JSON is YAML
    root = tmp_path / "shared"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-c", "from ldectl.cli.main import run; run()",
               "train", "--config", str(config), "--registry", str(root), "--json"]
    procs = [subprocess.Popen([*command, "--seed", str(seed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
             for seed in range(3)]
    outputs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [err.decode()[-500:] for _, err in outputs]
    ids = {json.loads(out)["run_id"] for out, _ in outputs}
    registry = Registry(root)
    listed = {m["run_id"]: m for m in registry.list_runs()}
    assert ids == set(listed)
    for run_id in ids:
        assert listed[run_id]["status"] == "finished"
        policy, _, _ = load_policy(registry.get(run_id).resolve_checkpoint("best"))
        assert sum(p.numel() for p in policy.parameters()) > 0


# -- the replay after the run --------------------------------------------------


def _replay_files(registry, run_id):
    return sorted(p.name for p in (registry.get(run_id).dir / "replay").glob("*")) if (
        registry.get(run_id).dir / "replay").is_dir() else []


def test_a_finished_run_drops_its_replay_unless_the_spec_keeps_it_and_an_interrupted_one_keeps_it(tmp_path):
    registry = Registry(tmp_path / "reg")
    dropped = train(tiny_spec(steps=320, checkpoint_every=160), registry=registry)
    assert dropped.status == "finished" and _replay_files(registry, dropped.run_id) == []
    removed = registry.get(dropped.run_id).manifest["replay_removed"]
    assert (removed["frames"], removed["by"]) == (320, "finish") and removed["bytes"] > 0

    kept = train(tiny_spec(steps=320, checkpoint_every=160, keep_replay=True), registry=registry)
    assert _replay_files(registry, kept.run_id) == ["seg_0.h5", "seg_160.h5"]
    assert "replay_removed" not in registry.get(kept.run_id).manifest

    iterations = {"n": 0}

    def stop_at_frame_240():
        iterations["n"] += 1
        return iterations["n"] == 15

    cut = train(tiny_spec(steps=320, checkpoint_every=160), registry=registry, should_stop=stop_at_frame_240)
    assert (cut.status, cut.frames) == ("interrupted", 240)
    assert _replay_files(registry, cut.run_id) == ["seg_0.h5", "seg_160.h5"]
    with h5py.File(registry.get(cut.run_id).dir / "replay" / "seg_0.h5", "r") as f:
        stored = f["tensors/data/obs/neighbours"]
        assert (stored.compression, stored.compression_opts) == ("gzip", 1)  # the spec's default, gzip-1
    assert train(None, registry=registry, resume=cut.run_id).frames == 320


def test_extending_a_finished_run_refills_an_empty_buffer_from_the_policy_and_says_so(tmp_path, caplog):
    registry = Registry(tmp_path / "reg")
    # 16 envs: 50 batched steps; updates (2 per step) start at frame 256 = warmup_steps, on step 16: 35 x 2
    finished = train(tiny_spec(steps=800), registry=registry)
    kept = train(tiny_spec(steps=800, keep_replay=True), registry=registry)
    assert finished.updates == kept.updates == 70

    with caplog.at_level(logging.WARNING, logger="ldectl.training.run"):
        longer = train(None, registry=registry, resume=finished.run_id, budget=BudgetSpec(steps=1120))
    # 20 more steps; the empty buffer holds warmup_steps = 256 transitions after 16 of them: 5 x 2 updates
    assert (longer.frames, longer.updates) == (1120, 80)
    assert len(longer.warnings) == 1 and "refilled from the policy" in longer.warnings[0]
    assert any("refilled from the policy" in r.getMessage() for r in caplog.records)
    notes = registry.get(finished.run_id).manifest["resume_notes"]
    assert [(n["kind"], n["frames"], n["refill"]) for n in notes] == [("replay-refilled", 800, 256)]

    exact = train(None, registry=registry, resume=kept.run_id, budget=BudgetSpec(steps=1120))
    assert (exact.updates, exact.warnings) == (110, [])  # the kept buffer: updates go on at once
    assert "resume_notes" not in registry.get(kept.run_id).manifest


def test_an_extended_run_interrupted_during_and_after_its_refill_resumes_exactly(tmp_path):
    # a 300-transition ring that starts empty at frame 480 and wraps at frame 780
    spec = tiny_spec(steps=480).model_copy(
        update={"algorithm": tiny_spec().algorithm.model_copy(update={"buffer_size": 300})}
    )
    registry = Registry(tmp_path / "reg")
    whole = train(spec, registry=registry)
    whole = train(None, registry=registry, resume=whole.run_id, budget=BudgetSpec(steps=960))

    cut = train(spec, registry=registry)

    def stop_after(n):
        iterations = {"n": 0}

        def stop():
            iterations["n"] += 1
            return iterations["n"] == n

        return stop

    first = train(None, registry=registry, resume=cut.run_id, budget=BudgetSpec(steps=960), should_stop=stop_after(10))
    assert (first.status, first.frames) == ("interrupted", 640)  # 160 of the 256 refill transitions
    second = train(None, registry=registry, resume=cut.run_id, should_stop=stop_after(15))
    assert (second.status, second.frames, second.warnings) == ("interrupted", 880, [])  # the ring has wrapped
    last = train(None, registry=registry, resume=cut.run_id)
    assert (last.status, last.frames) == ("finished", 960)

    a = load_checkpoint(registry.get(whole.run_id).resolve_checkpoint("last"))
    b = load_checkpoint(registry.get(cut.run_id).resolve_checkpoint("last"))
    for key in a.tensors:
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    assert _without_clock(registry.get(whole.run_id).read_metrics()) == _without_clock(registry.get(cut.run_id).read_metrics())


_KILL_DURING_THE_THIRD_SEGMENT_WRITE = """
import json, os, signal, sys
import h5py
from ldectl.specs.experiment import ExperimentSpec
from ldectl.store.registry import Registry
from ldectl.training import replay_store
from ldectl.training.run import train

real_save, real_create = replay_store.save_checkpoint, h5py.Group.create_dataset
segments = {"n": 0}

def create_then_die(self, name, *args, **kwargs):
    if name == "data/obs/obstacles":  # halfway through the segment's compressed tensors
        os.kill(os.getpid(), signal.SIGKILL)
    return real_create(self, name, *args, **kwargs)

def save(path, **kwargs):
    segments["n"] += 1
    if segments["n"] == 3:
        h5py.Group.create_dataset = create_then_die
    return real_save(path, **kwargs)

replay_store.save_checkpoint = save
train(ExperimentSpec.model_validate(json.loads(sys.argv[2])), registry=Registry(sys.argv[1]))
"""


def test_a_kill_during_a_compressed_segment_write_resumes_bit_exactly(tmp_path):
    spec = tiny_spec(steps=1600, eval_every=480, checkpoint_every=560).model_copy(
        update={"algorithm": tiny_spec().algorithm.model_copy(update={"buffer_size": 700})}
    )
    registry = Registry(tmp_path / "reg")
    whole = registry.get(train(spec, registry=registry).run_id)

    killed = subprocess.run(
        [sys.executable, "-c", _KILL_DURING_THE_THIRD_SEGMENT_WRITE, str(registry.root), spec.model_dump_json()],
        capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-500:]
    (run_id,) = [m["run_id"] for m in registry.list_runs() if m["run_id"] != whole.id]
    run = registry.get(run_id)
    assert run.manifest["status"] == "running"  # as a kill leaves it
    # segments of the checkpoints at 480 (best) and 560 (last), and the third one cut short
    files = _replay_files(registry, run_id)
    temps = [f for f in files if f.endswith(".tmp")]
    assert sorted(set(files) - set(temps)) == ["seg_0.h5", "seg_480.h5"]
    assert len(temps) == 1 and temps[0].startswith(".seg_560.h5."), files
    assert run.manifest["checkpoints"]["last"] == "checkpoints/step_560.h5"

    resumed = train(None, registry=registry, resume=run_id)
    assert (resumed.status, resumed.frames) == ("finished", 1600)
    a = load_checkpoint(whole.resolve_checkpoint("last"))
    b = load_checkpoint(run.resolve_checkpoint("last"))
    assert a.tensors.keys() == b.tensors.keys()
    # torch's global generator starts from a random state in each process and training never draws from it,
    # so the two processes' copies differ; every generator the run draws from is compared
    for key in a.tensors.keys() - {"rng/torch_cpu"}:
        assert torch.equal(a.tensors[key], b.tensors[key]), key
    # the killed session logged past its checkpoint at 560: the resume marker drops those records for readers
    raw = run.read_metrics()
    assert {"kind": "resume", "frames": 560} in raw
    assert len(raw) > len(whole.read_metrics()) + 1
    kept = [r for r in effective_records(raw) if r["kind"] != "resume"]
    assert _without_clock(kept) == _without_clock(whole.read_metrics())
    assert _replay_files(registry, run_id) == []  # finished: the replay is gone, the temp file with it
