"""The batched velocity solver behind cbf and orca: hand-worked projections, infeasibility, and a reference QP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from ldectl.algos.velocity_qp import Ball, HalfSpaces, solve_velocities
from ldectl.specs.controllers import SolverSpec

pytestmark = pytest.mark.usefixtures("one_thread")
F64 = torch.float64
SETTINGS = SolverSpec()


def solve(target, normals=(), offsets=(), *, v_max=10.0, box=None, reach=None, settings=SETTINGS):  # type: ignore[no-untyped-def]
    """One drone: ``normals`` (C, 3) · x ≥ ``offsets`` (C,)."""
    normal = torch.tensor(normals, dtype=F64).reshape(-1, 3).T[:, :, None]  # (3, C, 1)
    offset = torch.tensor(offsets, dtype=F64).reshape(-1, 1)
    halfspaces = HalfSpaces(normal, offset, torch.ones_like(offset))
    ball = None
    if reach is not None:
        centre, radius = reach
        ball = Ball(torch.tensor(centre, dtype=F64)[:, None], torch.tensor([radius], dtype=F64))
    solution = solve_velocities(torch.tensor(target, dtype=F64)[:, None], halfspaces, settings, v_max=v_max, box=box,
                                reach=ball)
    return solution.command[:, 0].numpy(), float(solution.violation[0])


def test_unconstrained_target_inside_the_speed_limit_is_kept() -> None:
    command, violation = solve([3.0, -4.0, 1.0])
    np.testing.assert_allclose(command, [3.0, -4.0, 1.0], atol=1e-4)
    assert violation == 0.0


def test_speed_limit_is_a_radial_projection() -> None:
    command, _ = solve([30.0, 40.0, 0.0])
    np.testing.assert_allclose(command, [6.0, 8.0, 0.0], atol=1e-3)


def test_one_half_space_meeting_the_speed_limit() -> None:
    # (10, 0, 0) onto y ≥ 2 inside ‖x‖ ≤ 10: the nearest point of the circle y = 2, (√96, 2, 0)
    command, violation = solve([10.0, 0.0, 0.0], [[0.0, 1.0, 0.0]], [2.0])
    np.testing.assert_allclose(command, [math.sqrt(96.0), 2.0, 0.0], atol=1e-3)
    assert violation < 1e-6


def test_two_half_spaces_meet_at_an_edge() -> None:
    # x ≤ 1 and y ≥ 1: (3, 0, 0) goes to the edge point (1, 1, 0)
    command, _ = solve([3.0, 0.0, 0.0], [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [-1.0, 1.0])
    np.testing.assert_allclose(command, [1.0, 1.0, 0.0], atol=1e-3)


def test_infeasible_half_spaces_minimise_the_worst_violation() -> None:
    # x ≥ 1 and x ≤ −1 cannot both hold: x = 0 violates each by 1, and y, z stay where the target has them
    command, violation = solve([5.0, 3.0, 0.0], [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], [1.0, 1.0])
    np.testing.assert_allclose(command, [0.0, 3.0, 0.0], atol=2e-2)
    assert violation == pytest.approx(1.0, abs=1e-3)


def test_reach_ball_limits_the_change() -> None:
    # at rest with 0.5 m/s of reach, full speed ahead becomes 0.5 m/s ahead
    command, _ = solve([10.0, 0.0, 0.0], reach=([0.0, 0.0, 0.0], 0.5))
    np.testing.assert_allclose(command, [0.5, 0.0, 0.0], atol=1e-3)
    # a current velocity beyond the speed limit (sensing noise) is pulled inside it first
    command, _ = solve([10.0, 0.0, 0.0], reach=([10.5, 0.0, 0.0], 0.2))
    assert np.linalg.norm(command) <= 10.0 + 1e-6


def test_box_action_space_clamps_each_axis() -> None:
    command, _ = solve([-3.0, 4.0, 12.0], box=(0.0, 10.0))
    np.testing.assert_allclose(command, [0.0, 4.0, 10.0], atol=1e-3)


def test_matches_a_reference_qp_on_random_instances() -> None:
    """Projection onto random half-spaces, the speed ball and a reach ball, against SciPy's SLSQP."""
    rng = np.random.default_rng(3)
    drones, count = 40, 6
    target = rng.normal(size=(3, drones)) * 6.0
    normal = rng.normal(size=(3, count, drones))
    normal /= np.linalg.norm(normal, axis=0)
    velocity = rng.normal(size=(3, drones)) * 3.0
    velocity *= np.minimum(1.0, 9.0 / np.linalg.norm(velocity, axis=0))
    offset = np.einsum("dcp,dp->cp", normal, velocity) - rng.uniform(0.0, 3.0, size=(count, drones))  # v is feasible
    mask = rng.uniform(size=(count, drones)) < 0.7
    radius = 2.0
    solution = solve_velocities(
        torch.tensor(target), HalfSpaces(torch.tensor(normal), torch.tensor(offset), torch.tensor(mask, dtype=F64)),
        SolverSpec(iterations=30), v_max=10.0, reach=Ball(torch.tensor(velocity), torch.full((drones,), radius, dtype=F64)),
    )
    compared = 0
    for p in range(drones):
        n, b, v, x0 = normal[:, :, p], offset[:, p], velocity[:, p], target[:, p]
        constraints = [{"type": "ineq", "fun": lambda y, c=c, n=n, b=b: n[:, c] @ y - b[c]}
                       for c in range(count) if mask[c, p]]
        constraints.append({"type": "ineq", "fun": lambda y: 100.0 - y @ y})
        constraints.append({"type": "ineq", "fun": lambda y, v=v: radius**2 - (y - v) @ (y - v)})
        ours = solution.command[:, p].numpy()
        assert min(c["fun"](ours) for c in constraints) > -1e-6  # feasible
        reference = minimize(lambda y, x0=x0: 0.5 * ((y - x0) ** 2).sum(), v, method="SLSQP",
                             constraints=constraints, options={"ftol": 1e-12, "maxiter": 300})
        if reference.success:  # SLSQP gives up on a few line searches; those instances are skipped
            np.testing.assert_allclose(ours, reference.x, atol=1e-4)
            compared += 1
    assert compared >= 30
    assert float(solution.violation.max()) < 1e-6


def test_masked_slots_hold_nothing() -> None:
    # slot 1 would demand x ≥ 50, far beyond the speed limit; masked out, it changes nothing
    normal = torch.tensor([[[0.0], [1.0]], [[1.0], [0.0]], [[0.0], [0.0]]], dtype=F64)  # (3, 2, 1)
    offset = torch.tensor([[2.0], [50.0]], dtype=F64)
    mask = torch.tensor([[1.0], [0.0]], dtype=F64)
    solution = solve_velocities(torch.tensor([[10.0], [0.0], [0.0]], dtype=F64), HalfSpaces(normal, offset, mask),
                                SETTINGS, v_max=10.0)
    np.testing.assert_allclose(solution.command[:, 0].numpy(), [math.sqrt(96.0), 2.0, 0.0], atol=1e-3)
    assert float(solution.violation[0]) < 1e-6


def test_planar_problems_solve_in_two_dimensions() -> None:
    normal = torch.tensor([[[0.0]], [[1.0]]], dtype=F64)  # (2, 1, 1): y ≥ 2
    solution = solve_velocities(torch.tensor([[10.0], [0.0]], dtype=F64),
                                HalfSpaces(normal, torch.tensor([[2.0]], dtype=F64), torch.ones(1, 1, dtype=F64)),
                                SETTINGS, v_max=10.0)
    np.testing.assert_allclose(solution.command[:, 0].numpy(), [math.sqrt(96.0), 2.0], atol=1e-3)
