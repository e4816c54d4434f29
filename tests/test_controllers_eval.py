"""Classical controllers, the evaluation runner and the `eval` / `bench env` commands."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ldectl.algos.controllers import CONTROLLERS, ApfController, StraightController
from ldectl.cli.main import app
from ldectl.evaluation.runner import evaluate, read_eval_records, write_eval_records
from ldectl.sim import AGGREGATE_NAMES, METRIC_KEYS
from ldectl.sim.types import Observation
from ldectl.specs import ExperimentSpec, load_scenario

EPISODES = 16


def run(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, list(args))


def one_drone_observation(to_slot, obstacle=None, scale: float = 10.0) -> Observation:  # type: ignore[no-untyped-def]
    """A single drone (B = N = 1) with its slot at ``to_slot`` metres and optionally one sensed obstacle."""
    self_features = torch.zeros(1, 1, 12)
    self_features[..., 3:6] = torch.tensor(to_slot) / scale
    obstacles = torch.zeros(1, 1, 1, 7)
    mask = torch.zeros(1, 1, 1, dtype=torch.bool)
    if obstacle is not None:
        centre, radius = obstacle
        obstacles[..., 0:3] = torch.tensor(centre) / scale
        obstacles[..., 6] = radius / scale
        mask[:] = True
    return Observation(self_features, torch.zeros(1, 1, 0, 6), torch.zeros(1, 1, 0, dtype=torch.bool), obstacles, mask)


def test_straight_flies_full_speed_then_lands_on_the_slot() -> None:
    straight = StraightController(load_scenario("s1"))
    far = straight(one_drone_observation([30.0, 40.0, 0.0]))
    torch.testing.assert_close(far, torch.tensor([[[6.0, 8.0, 0.0]]]))
    near = straight(one_drone_observation([0.3, 0.0, 0.4]))  # 0.5 m away: one step of 5 m/s lands on it
    torch.testing.assert_close(near, torch.tensor([[[3.0, 0.0, 4.0]]]))
    assert straight(one_drone_observation([0.0, 0.0, 0.0])).abs().max() == 0


def test_apf_steers_around_a_sphere_dead_ahead() -> None:
    apf = ApfController(load_scenario("s1"))
    # slot straight behind a sphere whose surface is 2 m ahead: the command must turn sideways, not stall
    command = apf(one_drone_observation([40.0, 0.0, 0.0], obstacle=([7.25, 0.0, 0.0], 5.0)))[0, 0]
    assert command.norm() > 0.5 * apf.scales.v_max
    assert command[1:].norm() > abs(float(command[0]))


def test_controllers_are_registered() -> None:
    assert {"straight", "apf"} <= set(CONTROLLERS)


@pytest.fixture(scope="module")
def s1_results():  # type: ignore[no-untyped-def]
    spec = load_scenario("s1")
    return {name: evaluate(CONTROLLERS[name](spec), "s1", "diamond-9", EPISODES, 0) for name in ("straight", "apf")}


def test_straight_hits_the_s1_obstacle_with_part_of_the_swarm(s1_results) -> None:  # type: ignore[no-untyped-def]
    rate = s1_results["straight"].records["obstacle_collision_rate"]
    assert rate.shape == (EPISODES,)
    assert 0.1 < rate.mean() < 0.95


def test_apf_collides_less_and_completes_on_the_same_episodes(s1_results) -> None:  # type: ignore[no-untyped-def]
    straight, apf = s1_results["straight"], s1_results["apf"]
    np.testing.assert_array_equal(straight.records["seed"], np.arange(EPISODES))
    np.testing.assert_array_equal(apf.records["seed"], straight.records["seed"])
    assert apf.metrics["collision_rate"]["mean"] <= 0.25 * straight.metrics["collision_rate"]["mean"]
    assert apf.metrics["completion_rate"]["mean"] >= 0.9


def test_straight_never_answers_an_encounter_and_apf_does(s1_results) -> None:  # type: ignore[no-untyped-def]
    # straight keeps its heading through every encounter; its stop on the slot is arrival, not a response
    straight, apf = s1_results["straight"].records, s1_results["apf"].records
    assert np.isnan(straight["response_time_s"]).all()
    assert (straight["unanswered_encounters"] > 0).all()
    answered = apf["response_time_s"][~np.isnan(apf["response_time_s"])]
    assert len(answered) == EPISODES and (answered > 0).all() and (answered < 5.0).all()


def test_result_json_has_every_metric_with_a_ci(s1_results) -> None:  # type: ignore[no-untyped-def]
    payload = s1_results["apf"].to_json()
    assert set(payload["metrics"]) == {AGGREGATE_NAMES[k] for k in METRIC_KEYS}
    for summary in payload["metrics"].values():
        assert set(summary) == {"mean", "std", "ci95", "n"}
    assert payload["metrics"]["completion_rate"]["n"] == EPISODES
    assert payload["energy_model"] == "zeng2019-2kg" and payload["run_id"] is None


def test_eval_records_round_trip_through_hdf5(s1_results, tmp_path) -> None:  # type: ignore[no-untyped-def]
    result = s1_results["straight"]
    write_eval_records(tmp_path / "eval.h5", result)
    attrs, records = read_eval_records(tmp_path / "eval.h5")
    assert attrs["scenario"] == "s1" and attrs["policy"] == "straight" and attrs["episodes"] == EPISODES
    assert set(records) == set(result.records)
    np.testing.assert_array_equal(records["collision_rate"], result.records["collision_rate"])


def test_eval_random_is_reproducible() -> None:
    first = run("eval", "straight", "--random", "10", "--seed", "0", "--json", "--device", "cpu")
    second = run("eval", "straight", "--random", "10", "--seed", "0", "--json", "--device", "cpu")
    assert first.exit_code == 0, first.stderr
    assert first.stdout == second.stdout
    payload = json.loads(first.stdout)
    assert payload["schema_version"] == 1 and payload["scenario"] == "random" and payload["episodes"] == 10
    assert all(summary["ci95"] is None or len(summary["ci95"]) == 2 for summary in payload["metrics"].values())


def test_eval_scenario_and_random_together_is_a_usage_error() -> None:
    result = run("eval", "apf", "--scenario", "s1", "--random", "3")
    assert result.exit_code == 2
    assert result.stderr.startswith("Error: ") and "--random" in result.stderr


def test_eval_help_quotes_the_defaults_of_the_experiment_spec() -> None:
    spec = ExperimentSpec()
    result = CliRunner().invoke(app, ["eval", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    text = " ".join(result.output.split())
    assert f"(default: {spec.training.eval_episodes})" in text
    assert f"else {spec.scenario})" in text and f"else {spec.formation})" in text
    assert f"[default: {spec.device}]" in text


def test_eval_unknown_controller_exits_5() -> None:
    result = run("eval", "no-such-policy", "--scenario", "s1")
    assert result.exit_code == 5
    assert result.stderr.startswith("Error: run or controller 'no-such-policy' not found: ")
    assert "apf, cbf, orca, straight" in result.stderr  # the message names the controllers there are


def test_eval_table_and_saved_trajectories(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "traj.h5"
    result = run("eval", "apf", "--scenario", "s1", "--formation", "line-5", "--episodes", "2", "--device", "cpu",
                 "--save-trajectories", str(path))
    assert result.exit_code == 0, result.stderr
    assert "completion_rate" in result.stdout and "95% CI" in result.stdout
    with h5py.File(path, "r") as f:
        steps = f["steps"][()]
        t = int(steps.max()) + 1
        assert f["positions"].shape == (t, 2, 5, 3) and f["velocities"].shape == (t, 2, 5, 3)
        assert f["obstacle_positions"].shape == (t, 2, 1, 3)
        assert f["obstacle_radius"].shape == (2, 1) and f["obstacle_mask"].shape == (2, 1)
        assert f["slot_targets"].shape == (2, 5, 3)
        assert f["collided"].shape == (t, 2, 5) and f["arrived"].dtype == np.bool_
        assert f.attrs["dt"] == pytest.approx(0.1) and f.attrs["policy"] == "apf"
        positions = f["positions"][()]
        np.testing.assert_allclose(positions[-1, :, :, :], positions[steps, np.arange(2)], atol=0)
        np.testing.assert_array_equal(f["seeds"][()], [0, 1])


def test_bench_env_json() -> None:
    result = run("bench", "env", "--envs", "2", "--agents", "3", "--steps", "2", "--device", "cpu", "--json")
    assert result.exit_code == 0, result.stderr
    payload = json.loads(result.stdout)
    assert {"agent_steps_per_s", "env_steps_per_s", "envs", "agents", "steps", "device"} <= set(payload)
    assert payload["envs"] == 2 and payload["agents"] == 3 and payload["device"] == "cpu"
