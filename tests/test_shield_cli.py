"""The harder scenarios, the CBF shield and --random over any random scenario, from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ldectl.algos.registry import build_algorithm_policy
from ldectl.cli.main import app
from ldectl.errors import SpecError
from ldectl.specs import ExperimentSpec, load_scenario
from ldectl.specs.experiment import BudgetSpec, LdeMaddpgSpec, MaddpgSpec, TrainingSpec
from ldectl.specs.loading import shipped_names
from ldectl.specs.scenario import DroneSpec, ObservationSpec
from ldectl.store.registry import Registry

pytestmark = pytest.mark.usefixtures("one_thread")

HARD = ("dense", "fast", "crossing", "gap", "swap", "random-dense", "random-fast")
SHORT_SWAP = """\
spec_version: 1
extends: swap
name: swap-short
episode: {t_max: 3.0}
"""


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, list(args))


def payload(*args: str) -> dict:  # type: ignore[type-arg]
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


# --------------------------------------------------------------------------- scenarios
def test_every_hard_scenario_ships_with_and_without_an_acceleration_limit() -> None:
    rows = {row["name"]: row for row in payload("scenarios", "list")["scenarios"]}
    for name in (*HARD, "s7"):
        assert rows[name]["physics"] == "first-order" and rows[name]["description"].startswith(("Hard because", "Paper"))
        limited = load_scenario(f"{name}-a5")
        assert limited.drone.dynamics == "double_integrator" and limited.drone.a_max == 5.0
        assert rows[f"{name}-a5"]["physics"] == "a_max 5 m/s²"
    assert {f"{name}-a5" for name in HARD} <= set(shipped_names("scenarios"))
    assert rows["random-dense"]["obstacles"] == "12-20" and rows["random-fast"]["obstacles"] == "3-6"


def test_an_extended_scenario_keeps_the_base_and_overrides_fields(tmp_path: Path) -> None:
    base, limited = load_scenario("dense"), load_scenario("dense-a5")
    assert limited.obstacles == base.obstacles and limited.observation == base.observation
    assert limited.drone.a_max == 5.0 and limited.drone.v_max == base.drone.v_max and limited.name == "dense-a5"
    loop = tmp_path / "loop.yaml"
    loop.write_text("extends: loop.yaml\n")
    with pytest.raises(SpecError, match="loop"):
        load_scenario(str(loop))
    result = invoke("validate", str(loop))
    assert result.exit_code == 3 and "extends" in result.output


def test_fast_obstacles_are_above_the_paper_speed_limit() -> None:
    speeds = [ob.peak_speed() for ob in load_scenario("fast").obstacles]
    assert min(speeds) >= 2.0 and max(speeds) <= 5.0


# --------------------------------------------------------------------------- eval --shield, --random
def test_eval_shield_takes_straight_to_zero_collisions(tmp_path: Path) -> None:
    swap = tmp_path / "swap-short.yaml"
    swap.write_text(SHORT_SWAP)
    bare = payload("eval", "straight", "--scenario", str(swap), "--formation", "line-5", "--episodes", "2")
    shielded = payload("eval", "straight", "--scenario", str(swap), "--formation", "line-5", "--episodes", "2",
                       "--shield", "cbf")
    assert bare["metrics"]["collision_rate"]["mean"] > 0.0
    assert shielded["policy"] == "straight+cbf" and shielded["metrics"]["collision_rate"]["mean"] == 0.0


def test_eval_unknown_shield_is_a_usage_error() -> None:
    result = invoke("eval", "straight", "--scenario", "s1", "--shield", "force-field")
    assert result.exit_code == 2 and result.stderr.startswith("Error: unknown shield 'force-field': --shield")


def test_random_draws_from_the_random_scenario_named() -> None:
    out = payload("eval", "straight", "--random", "2", "--scenario", "random-fast", "--device", "cpu")
    assert out["scenario"] == "random-fast" and out["episodes"] == 2
    result = invoke("eval", "straight", "--random", "2", "--scenario", "dense")
    assert result.exit_code == 2 and "fixed scenario" in result.stderr


def test_compare_shielded_entries(tmp_path: Path) -> None:
    swap = tmp_path / "swap-short.yaml"
    swap.write_text(SHORT_SWAP)
    out = payload("compare", "straight", "straight+cbf", "cbf", "--scenario", str(swap), "--formation", "line-5",
                  "--episodes", "2", "--baseline", "straight")
    entries = {e["entry"]: e for e in out["entries"]}
    assert entries["straight+cbf"]["shield"] == "cbf" and entries["straight"]["shield"] is None
    assert entries["straight+cbf"]["label"] == "straight+cbf"
    assert entries["straight+cbf"]["metrics"]["collision_rate"]["mean"] == 0.0
    # the shield over straight is the cbf controller
    assert entries["straight+cbf"]["metrics"]["completion_rate"] == entries["cbf"]["metrics"]["completion_rate"]
    result = invoke("compare", "straight+brakes", "--scenario", "s1", "--episodes", "2")
    assert result.exit_code == 2 and "unknown shield" in result.stderr


def test_compare_random_over_a_generator() -> None:
    out = payload("compare", "straight", "--random", "2", "--scenario", "random-dense", "--device", "cpu")
    assert out["scenario"] == "random-dense" and out["random"] is True and out["episodes"] == 2


# --------------------------------------------------------------------------- a trained run under the shield
@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Registry, Path]:  # type: ignore[no-untyped-def]
    from ldectl.training.run import train

    folder = tmp_path_factory.mktemp("shielded")
    swap = folder / "swap-short.yaml"
    swap.write_text(SHORT_SWAP)
    registry = Registry(folder / "reg")
    spec = ExperimentSpec(
        scenario=str(swap), formation="line-5", seed=0, name="one-step", budget=BudgetSpec(steps=2), device="cpu",
        training=TrainingSpec(num_envs=2, warmup_steps=100, eval_every=1000, eval_episodes=1, checkpoint_every=1000),
        algorithm=LdeMaddpgSpec(batch_size=8, buffer_size=100),
    )
    assert train(spec, registry=registry).status == "finished"
    return registry, swap


def test_a_trained_run_under_the_shield_is_stored_apart(trained) -> None:  # type: ignore[no-untyped-def]
    registry, swap = trained
    common = ("--scenario", str(swap), "--formation", "line-5", "--episodes", "2", "--device", "cpu",
              "--registry", str(registry.root))
    out = payload("eval", "one-step", *common, "--shield", "cbf")
    assert out["policy"] == "one-step+cbf" and out["run_id"] == registry.get("one-step").id
    evals = registry.get("one-step").refresh()["evals"]
    assert [e.get("shield") for e in evals] == ["cbf"]
    first = payload("compare", "one-step", "one-step+cbf", *common)
    entries = {e["entry"]: e for e in first["entries"]}
    # the shielded eval above is reused for the shielded entry only; the bare run is flown afresh
    assert entries["one-step+cbf"]["reused"] is True and entries["one-step"]["reused"] is False
    assert entries["one-step"]["shield"] is None and entries["one-step+cbf"]["shield"] == "cbf"
    again = payload("compare", "one-step", "one-step+cbf", *common)
    assert all(e["reused"] for e in again["entries"])
    assert {e["entry"]: e["metrics"] for e in again["entries"]} == {e["entry"]: e["metrics"] for e in first["entries"]}


# --------------------------------------------------------------------------- what a learner sees
def test_learners_read_their_own_velocity_where_it_is_state() -> None:
    observation = ObservationSpec()
    for algo in (LdeMaddpgSpec(), MaddpgSpec()):
        first = build_algorithm_policy(algo, DroneSpec(), observation)
        second = build_algorithm_policy(algo, DroneSpec(dynamics="double_integrator", a_max=5.0), observation)
        assert first.encoder.own_velocity is False and second.encoder.own_velocity is True
    forced = LdeMaddpgSpec(own_velocity=False)
    assert build_algorithm_policy(forced, DroneSpec(dynamics="double_integrator"), observation).encoder.own_velocity is False


def test_training_and_the_shield_under_second_order_dynamics_noise_and_latency(tmp_path: Path) -> None:
    from ldectl.training.run import train

    scenario = tmp_path / "swap-hard.yaml"
    scenario.write_text(SHORT_SWAP.replace("extends: swap", "extends: swap-a5") + (
        "observation: {position_noise: 0.1, velocity_noise: 0.1, latency_steps: 1}\n"
        "drone: {command_latency_steps: 1}\n"))
    registry = Registry(tmp_path / "reg")
    spec = ExperimentSpec(
        scenario=str(scenario), formation="line-5", seed=0, name="hard-step", budget=BudgetSpec(steps=4), device="cpu",
        training=TrainingSpec(num_envs=2, warmup_steps=100, eval_every=1000, eval_episodes=1, checkpoint_every=1000),
        algorithm=LdeMaddpgSpec(batch_size=8, buffer_size=100),
    )
    assert train(spec, registry=registry).status == "finished"
    loaded = load_scenario(str(scenario))
    assert loaded.drone.a_max == 5.0 and loaded.drone.command_latency_steps == 1  # merged over swap-a5's drone
    out = payload("eval", "hard-step", "--scenario", str(scenario), "--formation", "line-5", "--episodes", "2",
                  "--device", "cpu", "--registry", str(registry.root), "--shield", "cbf")
    assert out["policy"] == "hard-step+cbf"
    assert out["metrics"]["drone_collision_rate"]["mean"] == 0.0
