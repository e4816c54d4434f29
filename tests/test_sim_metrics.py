"""Per-episode metrics (docs/metrics.md, docs/energy.md) on scripted flights with hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ldectl.sim import AGGREGATE_NAMES, METRIC_KEYS, RECORD_KEYS, World
from ldectl.sim.energy import PowerModel
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.formation import PointsFormation
from ldectl.specs.obstacles import ObstacleSpec
from ldectl.specs.scenario import EnergySpec, EpisodeSpec, FixedScenarioSpec, MetricsSpec, SpawnSpec

F64 = torch.float64
ALL = torch.tensor([True])


def world(n: int = 1, spacing: float = 3.0, obstacles=(), goal=(100.0, 100.0, 100.0), t_max: float = 10.0,  # type: ignore[no-untyped-def]
          formation=None, num_envs: int = 1, metrics_spec: MetricsSpec | None = None) -> World:
    scenario = FixedScenarioSpec(
        episode=EpisodeSpec(dt=0.25, t_max=t_max),
        metrics=metrics_spec or MetricsSpec(),
        spawn=SpawnSpec(jitter=0.0, spacing=spacing),
        goal=goal,
        obstacles=[ObstacleSpec(position=p, radius=r) for p, r in obstacles],
    )
    formation = formation or PointsFormation(kind="points", points=[(4.0 * k, 0.0, 0.0) for k in range(n)])
    w = World(scenario, formation, num_envs, dtype=F64)
    w.reset(list(range(num_envs)))
    return w


def fly(w: World, *velocities: tuple[float, float, float], steps: int = 1) -> None:
    a = torch.tensor([list(velocities)], dtype=F64).expand(w.num_envs, -1, -1)
    for _ in range(steps):
        w.step(a)


def metrics(w: World) -> dict[str, float]:
    return {k: v[0].item() for k, v in w.finished_metrics(torch.ones(w.num_envs, dtype=torch.bool)).items()}


# --------------------------------------------------------------------------- keys
def test_metric_keys_and_aggregate_names() -> None:
    assert set(METRIC_KEYS) >= {
        "collision_rate", "drone_collision_rate", "obstacle_collision_rate", "episode_collision", "completion_rate",
        "mission_success", "timeout_rate", "flight_time_s", "arrival_time_s", "energy_kj", "swarm_energy_kj",
        "response_time_s", "unanswered_encounters", "formation_error_m", "min_separation_m", "min_clearance_m",
        "path_length_m", "boundary_violation_rate", "episode_reward",
    }
    assert AGGREGATE_NAMES["episode_collision"] == "episode_collision_rate"
    assert AGGREGATE_NAMES["mission_success"] == "mission_success_rate"
    assert AGGREGATE_NAMES["energy_kj"] == "energy_kj"
    w = World(load_scenario("s3"), load_formation("diamond-9"), 5)
    w.reset(range(5))
    w.step(torch.zeros(5, 9, 3))
    m = w.finished_metrics(torch.tensor([True, False, True, True, False]))
    assert tuple(m) == RECORD_KEYS
    assert all(v.shape == (3,) for v in m.values())
    assert m["seed"].tolist() == [0, 2, 3] and m["steps"].tolist() == [1, 1, 1]


# --------------------------------------------------------------------------- collisions
def test_drones_exactly_at_the_collision_distance_do_not_collide() -> None:
    w = world(2, spacing=1.5)  # x = 1 and 2.5; each closes 0.5 m: 0.5 m apart
    fly(w, (2.0, 0.0, 0.0), (-2.0, 0.0, 0.0))
    assert torch.linalg.vector_norm(w.positions[0, 0] - w.positions[0, 1]).item() == 0.5
    m = metrics(w)
    assert m["drone_collision_rate"] == 0.0 and m["episode_collision"] == 0.0
    assert m["min_separation_m"] == 0.5


def test_drones_just_inside_the_collision_distance_collide() -> None:
    w = world(2, spacing=1.5)
    fly(w, (2.04, 0.0, 0.0), (-2.04, 0.0, 0.0))  # 0.48 m apart
    fly(w, (-8.0, 0.0, 0.0), (8.0, 0.0, 0.0))  # and apart again: collisions stay counted
    m = metrics(w)
    assert m["drone_collision_rate"] == 1.0 and m["collision_rate"] == 1.0 and m["episode_collision"] == 1.0
    assert m["obstacle_collision_rate"] == 0.0
    assert m["min_separation_m"] == pytest.approx(0.48)
    assert w.collided.tolist() == [[True, True]]


def test_touching_an_obstacle_at_r_plus_body_radius() -> None:
    # the drone steps from x = 1 to x = 2; the sphere (r = 5) sits 5.25 m beyond: exactly touching distance
    w = world(1, obstacles=[((7.25, 1.0, 1.0), 5.0)])
    fly(w, (4.0, 0.0, 0.0))
    m = metrics(w)
    assert m["obstacle_collision_rate"] == 0.0
    assert m["min_clearance_m"] == pytest.approx(0.25)
    w = world(1, obstacles=[((7.24, 1.0, 1.0), 5.0)])
    fly(w, (4.0, 0.0, 0.0))
    m = metrics(w)
    assert m["obstacle_collision_rate"] == 1.0 and m["collision_rate"] == 1.0 and m["drone_collision_rate"] == 0.0
    assert m["min_clearance_m"] == pytest.approx(0.24)


def test_flying_into_an_obstacle_collides_and_fails_the_drone() -> None:
    # straight at the slot through a sphere standing on the segment
    w = world(1, obstacles=[((21.0, 1.0, 1.0), 5.0)], goal=(41.0, 1.0, 1.0), t_max=20.0)
    fly(w, (4.0, 0.0, 0.0), steps=40)  # 40 m: through the sphere onto the slot
    assert w.positions[0, 0].tolist() == pytest.approx([41.0, 1.0, 1.0])
    m = metrics(w)
    assert m["obstacle_collision_rate"] == 1.0
    assert m["completion_rate"] == 0.0 and m["mission_success"] == 0.0 and m["timeout_rate"] == 0.0
    assert math.isnan(m["flight_time_s"]) and m["arrival_time_s"] == pytest.approx(10.0)
    assert m["min_clearance_m"] == pytest.approx(-5.0)


# --------------------------------------------------------------------------- arrival, flight time, completion
def test_straight_flight_time_and_completion() -> None:
    # 10 m to the slot at 4 m/s with dt 0.25: 1 m a step, on the slot at step 10 = 2.5 s
    w = world(1, goal=(11.0, 1.0, 1.0))
    fly(w, (4.0, 0.0, 0.0), steps=10)
    m = metrics(w)
    assert m["flight_time_s"] == pytest.approx(2.5) and m["arrival_time_s"] == pytest.approx(2.5)
    assert m["completion_rate"] == 1.0 and m["mission_success"] == 1.0 and m["timeout_rate"] == 0.0
    assert m["path_length_m"] == pytest.approx(10.0)
    assert m["formation_error_m"] == pytest.approx(0.0)
    assert w.arrived.tolist() == [[True]]


def test_flight_time_is_the_last_drone_and_arrival_time_the_mean() -> None:
    formation = PointsFormation(kind="points", points=[(0.0, 0.0, 0.0), (3.0, 0.0, 0.0)])
    w = world(2, spacing=3.0, goal=(12.5, 1.0, 1.0), formation=formation)  # slots x = 11 and 14: 10 m each
    for k in range(1, 14):
        fast = (4.0, 0.0, 0.0) if k <= 10 else (0.0, 0.0, 0.0)
        slow = (4.0, 0.0, 0.0) if k <= 5 else ((2.0, 0.0, 0.0) if k <= 15 else (0.0, 0.0, 0.0))
        fly(w, fast, slow)
    # the second drone: 5 m in 5 steps, then 0.5 m a step: on its slot at step 15 — not yet
    m = metrics(w)
    assert math.isnan(m["flight_time_s"]) and m["arrival_time_s"] == pytest.approx(2.5)
    assert m["completion_rate"] == 0.5 and m["timeout_rate"] == 0.5 and m["mission_success"] == 0.0
    fly(w, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), steps=2)  # step 15: arrived
    m = metrics(w)
    assert m["flight_time_s"] == pytest.approx(15 * 0.25)
    assert m["arrival_time_s"] == pytest.approx((2.5 + 3.75) / 2)
    assert m["mission_success"] == 1.0


def test_timeout_when_nobody_arrives() -> None:
    w = world(2, t_max=1.0)
    fly(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), steps=4)
    m = metrics(w)
    assert m["timeout_rate"] == 1.0 and m["completion_rate"] == 0.0
    assert math.isnan(m["arrival_time_s"]) and math.isnan(m["flight_time_s"])
    assert m["path_length_m"] == 0.0 and m["steps"] == 4


# --------------------------------------------------------------------------- energy
def test_constant_horizontal_speed_energy_is_power_times_time() -> None:
    spec = EnergySpec()
    w = world(1, t_max=5.0)
    fly(w, (3.0, 4.0, 0.0), steps=20)  # V = 5 m/s for 5 s
    m = metrics(w)
    assert m["energy_kj"] == pytest.approx(spec.power(5.0) * 5.0 / 1000.0)
    assert m["swarm_energy_kj"] == pytest.approx(m["energy_kj"])
    assert m["path_length_m"] == pytest.approx(25.0)


def test_hover_and_climb_energy() -> None:
    spec = EnergySpec()
    w = world(2, t_max=2.0)
    fly(w, (0.0, 0.0, 0.0), (0.0, 0.0, 2.0), steps=8)
    e = w.finished_metrics(ALL)
    per_drone = [spec.power(0.0) * 2.0 / 1000.0, spec.power(0.0, 2.0) * 2.0 / 1000.0]
    assert spec.power(0.0, 2.0) == pytest.approx(spec.power(0.0) + 40.0)  # W · v_z = 20 N · 2 m/s
    assert e["energy_kj"].item() == pytest.approx(sum(per_drone) / 2)
    assert e["swarm_energy_kj"].item() == pytest.approx(sum(per_drone))
    assert spec.power(0.0) == pytest.approx(168.5, abs=0.1) and spec.power(10.0) == pytest.approx(126.0, abs=0.5)


def test_energy_stops_at_arrival() -> None:
    spec = EnergySpec()
    w = world(1, goal=(11.0, 1.0, 1.0))
    fly(w, (4.0, 0.0, 0.0), steps=10)
    fly(w, (0.0, 0.0, 0.0), steps=3)  # hovering on the slot costs nothing more
    assert metrics(w)["energy_kj"] == pytest.approx(spec.power(4.0) * 2.5 / 1000.0)


def zeng_power(spec: EnergySpec, v: float, climb: float) -> float:
    """Zeng, Xu and Zhang 2019, written out as published (a check independent of the cancellation-free form)."""
    u_tip, v0 = spec.tip_speed, spec.hover_induced_velocity
    blade = spec.blade_profile_power * (1.0 + 3.0 * v * v / u_tip**2)
    induced = spec.induced_power * math.sqrt(math.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v * v / (2.0 * v0 * v0))
    parasite = 0.5 * spec.fuselage_drag_ratio * spec.air_density * spec.rotor_solidity * spec.rotor_area * v**3
    return blade + induced + parasite + spec.weight * max(climb, 0.0)


def test_power_model_matches_the_published_formula() -> None:
    spec = EnergySpec()
    model = PowerModel.from_spec(spec)
    v = torch.tensor([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [10.0, 0.0, -2.0], [0.0, 7.0, 1.5], [25.0, 0.0, 0.0]], dtype=F64)
    expect = [zeng_power(spec, math.hypot(x, y), z) for x, y, z in v.tolist()]
    assert model.power(v).tolist() == pytest.approx(expect, rel=1e-12)
    assert [spec.power(math.hypot(x, y), z) for x, y, z in v.tolist()] == pytest.approx(expect, rel=1e-12)


# --------------------------------------------------------------------------- response time
def encounter_world(goal=(100.0, 100.0, 100.0), metrics_spec: MetricsSpec | None = None) -> World:  # type: ignore[no-untyped-def]
    # flying +x at 1 m a step from x = 1: the sphere's surface (centre x = 21, r = 5) is 10 m away after step 5
    return world(1, obstacles=[((21.0, 1.0, 1.0), 5.0)], goal=goal, metrics_spec=metrics_spec)


def test_scripted_turn_gives_the_response_time() -> None:
    w = encounter_world()
    sensed_at = None
    for k in range(1, 13):
        v = (4.0, 0.0, 0.0) if k <= 7 else (0.0, 4.0, 0.0)  # a 90° turn at step 8
        w.step(torch.tensor([[v]], dtype=F64))
        if sensed_at is None and w.observe().obstacle_mask.any():
            sensed_at = k
    assert sensed_at == 5
    m = metrics(w)
    assert m["response_time_s"] == pytest.approx(3 * 0.25)
    assert m["unanswered_encounters"] == 0.0


@pytest.mark.parametrize(("beyond_deg", "answered"), [(-10.0, False), (-1.0, False), (1.0, True), (30.0, True)])
def test_only_turns_beyond_the_response_angle_answer(beyond_deg: float, answered: bool) -> None:
    w = encounter_world()
    a = math.radians(MetricsSpec().response_angle_deg + beyond_deg)
    for k in range(1, 10):
        v = (4.0, 0.0, 0.0) if k <= 6 else (4.0 * math.cos(a), 4.0 * math.sin(a), 0.0)
        w.step(torch.tensor([[v]], dtype=F64))
    m = metrics(w)
    if answered:
        assert m["response_time_s"] == pytest.approx(2 * 0.25) and m["unanswered_encounters"] == 0.0
    else:
        assert math.isnan(m["response_time_s"]) and m["unanswered_encounters"] == 1.0


@pytest.mark.parametrize(("response_angle_deg", "turn_deg", "answered"), [(15.0, 20.0, True), (45.0, 40.0, False)])
def test_the_scenario_sets_the_response_angle(response_angle_deg: float, turn_deg: float, answered: bool) -> None:
    # under the default 30° the 20° turn would not answer and the 40° turn would
    w = encounter_world(metrics_spec=MetricsSpec(response_angle_deg=response_angle_deg))
    a = math.radians(turn_deg)
    for k in range(1, 10):
        v = (4.0, 0.0, 0.0) if k <= 6 else (4.0 * math.cos(a), 4.0 * math.sin(a), 0.0)
        w.step(torch.tensor([[v]], dtype=F64))
    assert (metrics(w)["unanswered_encounters"] == 0.0) is answered


def test_stopping_answers_an_encounter() -> None:
    w = encounter_world()
    fly(w, (4.0, 0.0, 0.0), steps=5)
    fly(w, (0.0, 0.0, 0.0))
    assert metrics(w)["response_time_s"] == pytest.approx(0.25)


def test_no_encounter_after_arrival() -> None:
    # the slot sits where the drone is when the sphere comes into range (x = 6)
    w = encounter_world(goal=(6.0, 1.0, 1.0))
    fly(w, (4.0, 0.0, 0.0), steps=5)
    fly(w, (0.0, 0.0, 0.0), steps=2)
    m = metrics(w)
    assert m["unanswered_encounters"] == 0.0 and math.isnan(m["response_time_s"])


def test_obstacle_in_range_at_spawn_is_no_encounter() -> None:
    w = world(1, obstacles=[((1.0, 14.0, 1.0), 5.0)])  # surface 8 m from the spawn
    fly(w, (4.0, 0.0, 0.0), steps=4)
    assert metrics(w)["unanswered_encounters"] == 0.0


# --------------------------------------------------------------------------- the rest
def test_boundary_violations_and_episode_reward() -> None:
    w = world(2)
    rewards = []
    for vz in (-4.0, -4.0, 4.0, 4.0):  # drone 1: z = 0 (on the wall), −1 (outside), 0, 1
        r = w.step(torch.tensor([[(0.0, 0.0, 0.0), (0.0, 0.0, vz)]], dtype=F64))
        rewards.append(r.team_reward[0].item())
    m = metrics(w)
    assert m["boundary_violation_rate"] == 0.5
    assert m["episode_reward"] == pytest.approx(sum(rewards))


def test_min_clearance_is_nan_without_obstacles() -> None:
    w = world(2)
    fly(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    m = metrics(w)
    assert math.isnan(m["min_clearance_m"])
    assert m["min_separation_m"] == pytest.approx(3.0)
    assert math.isnan(m["response_time_s"]) and m["unanswered_encounters"] == 0.0


def test_metrics_restart_after_reset_at() -> None:
    w = world(1, goal=(11.0, 1.0, 1.0), num_envs=2)
    fly(w, (4.0, 0.0, 0.0), steps=10)
    assert metrics(w)["mission_success"] == 1.0
    w.reset_at(torch.tensor([True, False]), [7])
    m = w.finished_metrics(torch.ones(2, dtype=torch.bool))
    assert m["mission_success"].tolist() == [0.0, 1.0]
    assert m["steps"].tolist() == [0, 10] and m["path_length_m"].tolist() == [0.0, pytest.approx(10.0)]
    assert np.isnan(m["flight_time_s"][0].item())
