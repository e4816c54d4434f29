"""The cbf filter and shield and the orca controller: hand-worked commands, then scripted flights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ldectl.algos.cbf import SHIELDS, CbfController, CbfFilter, CbfShield
from ldectl.algos.control_base import ScenarioScales, closing_speed_limit
from ldectl.algos.controllers import CONTROLLERS, StraightController
from ldectl.algos.orca import OrcaController, orca_halfspace
from ldectl.evaluation.runner import evaluate
from ldectl.sim.types import Observation
from ldectl.specs import load_formation, load_scenario
from ldectl.specs.controllers import OrcaSpec
from ldectl.specs.formation import LineFormation
from ldectl.specs.scenario import DroneSpec, EpisodeSpec, FixedScenarioSpec, SpawnSpec

pytestmark = pytest.mark.usefixtures("one_thread")
SCALE = 10.0  # position_scale and velocity_scale of the default observation


def observe(drones, obstacles=()) -> Observation:  # type: ignore[no-untyped-def]
    """B = 1 environment; ``drones`` = [(position, velocity, slot offset)], each sensing all others (K = N − 1);
    ``obstacles`` = [(centre, velocity, radius)], sensed by every drone."""
    n, m = len(drones), len(obstacles)
    self_features = torch.zeros(1, n, 12)
    neighbours = torch.zeros(1, n, max(n - 1, 0), 6)
    obstacle_rows = torch.zeros(1, n, m, 7)
    for i, (position, velocity, to_slot) in enumerate(drones):
        self_features[0, i, 0:3] = torch.tensor(velocity) / SCALE
        self_features[0, i, 3:6] = torch.tensor(to_slot) / SCALE
        others = [j for j in range(n) if j != i]
        for k, j in enumerate(others):
            neighbours[0, i, k, 0:3] = (torch.tensor(drones[j][0]) - torch.tensor(position)) / SCALE
            neighbours[0, i, k, 3:6] = torch.tensor(drones[j][1]) / SCALE
        for k, (centre, obstacle_velocity, radius) in enumerate(obstacles):
            obstacle_rows[0, i, k, 0:3] = (torch.tensor(centre) - torch.tensor(position)) / SCALE
            obstacle_rows[0, i, k, 3:6] = torch.tensor(obstacle_velocity) / SCALE
            obstacle_rows[0, i, k, 6] = radius / SCALE
    return Observation(self_features, neighbours, torch.ones(1, n, max(n - 1, 0), dtype=torch.bool), obstacle_rows,
                       torch.ones(1, n, m, dtype=torch.bool))


# --------------------------------------------------------------------------- the barrier
def test_first_order_barrier_allows_gamma_of_the_gap_per_step() -> None:
    scales = ScenarioScales.from_scenario(load_scenario("s1"))
    limit = closing_speed_limit(torch.tensor([2.0, -0.5]), torch.tensor([9.0, 0.0]), scales, 0.2, math.inf)
    torch.testing.assert_close(limit, torch.tensor([4.0, -1.0]))  # γ·gap/dt; a negative gap must be won back


def test_braking_barrier_hand_values() -> None:
    # a = 5 m/s², dt = 0.1 s
    scales = ScenarioScales.from_scenario(load_scenario("s7-a5"))
    gap, closing = torch.tensor([10.0, 10.0, 0.2]), torch.tensor([10.0, 0.0, 10.0])
    limit = closing_speed_limit(gap, closing, scales, 1.0, 5.0)
    # 10 m/s with exactly its 10 m braking distance left (h = 0): braking by a·dt keeps h = 0, so 9.5 m/s;
    # at rest 10 m away: any speed c with c²/10 + 0.05·c ≤ 10 − 0, √(0.0625 + 100) − 0.25 = 9.753…;
    # 10 m/s with 0.2 m left: S = 0.2 − 0.5 < 0, retreat at 2S/dt = −6 m/s
    torch.testing.assert_close(limit, torch.tensor([9.5, math.sqrt(100.0625) - 0.25, -6.0]))
    decaying = closing_speed_limit(torch.tensor([10.0]), torch.tensor([0.0]), scales, 0.2, 5.0)
    torch.testing.assert_close(decaying, torch.tensor([math.sqrt(20.0625) - 0.25]))  # S = 10 − 0.8·10 = 2


def test_cbf_slows_the_approach_to_a_sphere_ahead() -> None:
    # the surface margin is 7.55 − 5 − 0.25 − 0.3 = 2 m away: at most γ·2/dt = 4 m/s toward it
    cbf = CbfFilter(load_scenario("s1"))
    obs = observe([((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (40.0, 0.0, 0.0))], [((7.55, 0.0, 0.0), (0.0, 0.0, 0.0), 5.0)])
    command = cbf(obs, torch.tensor([[[10.0, 0.0, 0.0]]]))
    torch.testing.assert_close(command, torch.tensor([[[4.0, 0.0, 0.0]]]), atol=1e-3, rtol=0)
    # a sideways nominal command is left alone
    command = cbf(obs, torch.tensor([[[0.0, 6.0, 0.0]]]))
    torch.testing.assert_close(command, torch.tensor([[[0.0, 6.0, 0.0]]]), atol=1e-3, rtol=0)


def test_cbf_counts_a_moving_obstacle_velocity() -> None:
    # the same sphere coming at the drone at 3 m/s: the closing bound is 4 m/s, so the drone backs off at 1 m/s
    cbf = CbfFilter(load_scenario("s1"))
    obs = observe([((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (40.0, 0.0, 0.0))], [((7.55, 0.0, 0.0), (-3.0, 0.0, 0.0), 5.0)])
    command = cbf(obs, torch.tensor([[[10.0, 0.0, 0.0]]]))
    torch.testing.assert_close(command, torch.tensor([[[1.0, 0.0, 0.0]]]), atol=1e-3, rtol=0)


def test_cbf_splits_a_head_on_pair() -> None:
    # 2.7 m apart at 5 m/s each: gap 2.7 − 0.7 = 2 m, pair bound γ·2/dt = 4 m/s, each drone takes half
    # around the mean velocity 0: 2 m/s toward the other at most
    cbf = CbfFilter(load_scenario("s1"))
    obs = observe([((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (40.0, 0.0, 0.0)),
                   ((2.7, 0.0, 0.0), (-5.0, 0.0, 0.0), (-40.0, 0.0, 0.0))])
    command = cbf(obs, torch.tensor([[[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]]]))
    torch.testing.assert_close(command, torch.tensor([[[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]]), atol=1e-3, rtol=0)


def test_cbf_under_an_acceleration_limit_stays_within_reach_and_sensing() -> None:
    scenario = load_scenario("s7-a5")
    cbf = CbfFilter(scenario)
    obs = observe([((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (40.0, 0.0, 0.0))])
    command = cbf(obs, torch.tensor([[[10.0, 0.0, 0.0]]]))
    torch.testing.assert_close(command, torch.tensor([[[3.5, 0.0, 0.0]]]), atol=1e-3, rtol=0)  # a_max·dt = 0.5
    # at 9 m/s, stopping before an obstacle just out of sight, 10 − 0.25 − 0.3 = 9.45 m ahead, allows
    # c with c²/10 + 0.05·c ≤ 9.45 − 0.05·9: √(0.0625 + 90) − 0.25 = 9.24 m/s, below the 9.5 m/s in reach
    fast = observe([((0.0, 0.0, 0.0), (9.0, 0.0, 0.0), (40.0, 0.0, 0.0))])
    cap = float(cbf(fast, torch.tensor([[[10.0, 0.0, 0.0]]]))[0, 0, 0])
    assert cap == pytest.approx(math.sqrt(90.0625) - 0.25, abs=1e-3)


# --------------------------------------------------------------------------- ORCA half-spaces
def test_orca_head_on_pair_passes_on_the_right() -> None:
    # A at 0 going +x at 1 m/s, B 3 m ahead coming back: relative velocity (2, 0, 0) on the cone's axis.
    # Cone: a = 9, b = 6, c = 4, t = 2/3, ww = 0, so n = p × ẑ/|p × ẑ| = (0, −1, 0) and u = R·t·n = n/3;
    # A's half-plane is v_y ≤ −1/6, B's v_y ≥ 1/6: each turns right by half of u
    orca = OrcaController(load_scenario("s1"), OrcaSpec(neighbour_margin=0.0))
    obs = observe([((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.1, 0.0, 0.0)),
                   ((3.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (-0.1, 0.0, 0.0))])
    command = orca(obs)
    torch.testing.assert_close(command, torch.tensor([[[1.0, -1 / 6, 0.0], [-1.0, 1 / 6, 0.0]]]), atol=1e-3, rtol=0)


def test_orca_crossing_pair_hand_worked() -> None:
    # A at (−2, 0, 0) going +x, B at (0, −2, 0) going +y, both at 1 m/s: they would meet at the origin at t = 2.
    # p = (2, −2, 0), v = (1, −1, 0): t = 1/2, ww = 0, n_A = (−1, −1, 0)/√2, u = R·t·n = n/4;
    # A moves by u/2 = n/8, B by the opposite: B passes in front
    orca = OrcaController(load_scenario("s1"), OrcaSpec(neighbour_margin=0.0))
    obs = observe([((-2.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.1, 0.0, 0.0)),
                   ((0.0, -2.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.1, 0.0))])
    shift = 0.125 / math.sqrt(2.0)
    command = orca(obs)
    torch.testing.assert_close(command, torch.tensor([[[1.0 - shift, -shift, 0.0], [shift, 1.0 + shift, 0.0]]]),
                               atol=1e-3, rtol=0)


def test_orca_cone_and_cutoff_half_spaces() -> None:
    # cone: p = (3, 1, 0), v = (2, 0, 0), R = 0.5, τ = 2: a = 10, b = 6, c = 4 − 4/9.75,
    # t = (6 + √(36 − 10c))/10 = 0.63203, ww = v − t·p, n = ww/|ww|, u = (R·t − |ww|)·n
    p, v = torch.tensor([3.0, 1.0, 0.0], dtype=torch.float64), torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64)
    normal, change = orca_halfspace(p, v, 0.5, 2.0, 0.1)
    c = 4.0 - 4.0 / 9.75
    t = (6.0 + math.sqrt(36.0 - 10.0 * c)) / 10.0
    ww = np.array([2.0 - 3.0 * t, -t, 0.0])
    n = ww / np.linalg.norm(ww)
    np.testing.assert_allclose(normal.numpy(), n, atol=1e-9)
    np.testing.assert_allclose(change.numpy(), (0.5 * t - np.linalg.norm(ww)) * n, atol=1e-9)
    # v + u lies on the cone: its angle with p is asin(R/|p|)
    boundary = (v + change).numpy()
    angle = math.acos(boundary @ p.numpy() / np.linalg.norm(boundary) / math.sqrt(10.0))
    assert angle == pytest.approx(math.asin(0.5 / math.sqrt(10.0)))
    # cut-off sphere: p = (4, 0, 0), v = (0, 0.5, 0): w = (−2, 0.5, 0) points away from p, past the silhouette
    normal, change = orca_halfspace(torch.tensor([4.0, 0.0, 0.0]), torch.tensor([0.0, 0.5, 0.0]), 0.5, 2.0, 0.1)
    w = np.array([-2.0, 0.5, 0.0])
    np.testing.assert_allclose(normal.numpy(), w / np.linalg.norm(w), atol=1e-6)
    np.testing.assert_allclose(change.numpy(), (0.25 - np.linalg.norm(w)) * w / np.linalg.norm(w), atol=1e-6)
    # already colliding: separate within one step, w = v − p/dt
    normal, change = orca_halfspace(torch.tensor([0.3, 0.0, 0.0]), torch.tensor([0.0, 0.0, 0.0]), 0.5, 2.0, 0.1)
    np.testing.assert_allclose(normal.numpy(), [-1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(change.numpy(), [-(0.5 / 0.1 - 3.0), 0.0, 0.0], atol=1e-6)


# --------------------------------------------------------------------------- flights
def head_on(**drone) -> FixedScenarioSpec:  # type: ignore[no-untyped-def]
    """Two drones 12 m apart that swap places on an exact head-on course."""
    return FixedScenarioSpec(spawn=SpawnSpec(layout="formation", jitter=0.0), slot_assignment="opposite",
                             episode=EpisodeSpec(t_max=12.0), drone=DroneSpec(**drone))


PAIR = LineFormation(kind="line", count=2, spacing=12.0)


def test_head_on_swap_orca_passes_and_cbf_stops_short() -> None:
    orca = evaluate(OrcaController(head_on()), head_on(), PAIR, 1, 0)
    assert orca.records["collision_rate"][0] == 0.0 and orca.records["completion_rate"][0] == 1.0
    assert orca.records["min_separation_m"][0] >= 0.5
    # the filter alone only brakes along the line between them: safe, and stuck (the CBF deadlock)
    cbf = evaluate(CbfController(head_on()), head_on(), PAIR, 1, 0)
    assert cbf.records["collision_rate"][0] == 0.0 and cbf.records["timeout_rate"][0] == 1.0
    assert cbf.records["min_separation_m"][0] == pytest.approx(0.7, abs=0.05)  # the margin of 0.2 m kept
    straight = evaluate(StraightController(head_on()), head_on(), PAIR, 1, 0)
    assert straight.records["drone_collision_rate"][0] == 1.0


def test_sphere_dead_ahead_cbf_never_touches_it_under_either_physics() -> None:
    for drone in ({}, {"dynamics": "double_integrator", "a_max": 5.0}):
        scenario = load_scenario("s1").model_copy(update={"drone": DroneSpec(**drone)})
        result = evaluate(CbfController(scenario), scenario, "line-5", 4, 0)
        assert result.records["collision_rate"].max() == 0.0
        assert result.records["min_clearance_m"].min() > 0.0


def test_shield_drives_straight_to_zero_collisions_on_swap_grid_25() -> None:
    scenario, formation = load_scenario("swap"), load_formation("grid-25")
    bare = evaluate(StraightController(scenario), scenario, formation, 2, 0)
    shielded = evaluate(CbfShield(StraightController(scenario), scenario), scenario, formation, 2, 0,
                        policy_name="straight+cbf")
    assert bare.records["collision_rate"].mean() > 0.5
    assert shielded.records["collision_rate"].max() == 0.0
    assert shielded.policy == "straight+cbf" and set(SHIELDS) == {"cbf"}


@pytest.mark.parametrize("name", ["cbf", "orca"])
def test_controllers_fly_grid_25_in_one_batch(name: str) -> None:
    scenario = load_scenario("s7-a5")
    result = evaluate(CONTROLLERS[name](scenario), scenario, "grid-25", 2, 0)
    assert result.records["drone_collision_rate"].max() == 0.0
    assert np.isfinite(result.records["path_length_m"]).all()
