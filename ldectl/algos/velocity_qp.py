"""The batched velocity solver behind ``cbf`` and ``orca``: the command closest to a target under constraints.

For each of P drones (all environments and drones flattened) it solves

    minimise    ½‖x − x₀‖² + w·t
    subject to  nᵢ·x ≥ bᵢ − t    for every half-space i (barrier or ORCA constraints),   t ≥ 0,
                ‖x‖ ≤ v_max       (or lo ≤ x ≤ hi per axis: the ``box`` action space),
                ‖x − c‖ ≤ R       (optional: the commands whose effect one step can reach),

so when the half-spaces can all hold (t = 0) x is the Euclidean projection of
the target x₀ onto the feasible set, and when they cannot it minimises their
worst violation t first (``w`` is large against the distances involved) and
the distance to x₀ second, like RVO2's fallback linear program. The speed
limit and the reach ball are never relaxed: hovering or keeping the current
velocity always meets both, so they always intersect.

Method: a primal-dual interior-point method (the nonlinear form of Boyd &
Vandenberghe §11.7) with a fixed number of Newton steps
(:class:`~ldectl.specs.controllers.SolverSpec`). Every constraint g(x, t) ≥ 0
has a multiplier λ > 0; each step aims at λ·g = σ·(mean λ·g), eliminates the
multipliers from the Newton system, solves the remaining (D + 1)×(D + 1)
system in (x, t) by an explicit Cholesky factorisation, and moves at most
``boundary_fraction`` of the way to the nearest bound of g or λ, so every
iterate stays strictly inside the speed limit and the reach ball. The start is
strictly inside both, with t above the worst violation. A drone whose mean
complementarity has fallen below 1e-13 stops moving. Velocities are divided by
v_max inside, and the arithmetic is float64 (the ratios λ/g grow like one over
the remaining gap).

Layout: components first, drones last, as in the simulator's geometry
(``x`` (D, P), normals (D, C, P), offsets and masks (C, P)), so every operation
is element-wise over long rows. There is no data-dependent branching: the cost
of a call is the same for every drone and every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ldectl.specs.controllers import SolverSpec

_TINY = 1e-12
_FAR = 1e30  # a step length that bounds nothing
_MU_FLOOR = 1e-13  # mean complementarity (in units of v_max) below which a drone's solution is final


@dataclass
class HalfSpaces:
    """Constraints n·x ≥ b of P drones: ``normal`` (D, C, P), ``offset`` (C, P) m/s, ``mask`` (C, P) float 0/1
    (0: no constraint in that slot)."""

    normal: torch.Tensor
    offset: torch.Tensor
    mask: torch.Tensor


@dataclass
class Ball:
    """The constraint ‖x − centre‖ ≤ radius: ``centre`` (D, P), ``radius`` (P,), m/s."""

    centre: torch.Tensor
    radius: torch.Tensor


@dataclass
class Solution:
    """``command`` (D, P) m/s; ``violation`` (P,): the worst half-space violation left, m/s (0 when all hold)."""

    command: torch.Tensor
    violation: torch.Tensor


def solve_velocities(
    target: torch.Tensor,
    halfspaces: HalfSpaces,
    settings: SolverSpec,
    *,
    v_max: float,
    box: tuple[float, float] | None = None,
    reach: Ball | None = None,
    speed_limit: torch.Tensor | None = None,
) -> Solution:
    """The command closest to ``target`` (D, P) m/s inside ``halfspaces`` (soft, one shared slack), the speed
    limit (the ball of radius ``v_max``, or a smaller ``speed_limit`` (P,) per drone, or the per-axis ``box``
    [lo, hi]) and the ``reach`` ball (its centre, the current velocity, is first pulled just inside the speed
    limit: sensing noise, or a lowered limit, can put it outside)."""
    inv = 1.0 / v_max
    dims, count, drones = halfspaces.normal.shape
    out_dtype, device = target.dtype, target.device
    dtype = torch.float64  # the multipliers' ratios λ/g grow like 1/gap: float32 runs out of digits
    target, normal_in, offset_in = target.to(dtype), halfspaces.normal.to(dtype), halfspaces.offset.to(dtype)
    x0 = target * inv
    mask = halfspaces.mask.to(dtype)
    lo, hi = (None, None) if box is None else (box[0] * inv, box[1] * inv)

    # linear constraints A·z ≥ c on z = (x, t): the half-spaces (padding made harmless: 0·x + t ≥ −1),
    # t ≥ 0, and the box faces
    rows = [torch.cat([normal_in * mask, torch.ones(1, count, drones, dtype=dtype, device=device)])]
    offsets = [torch.where(mask > 0, offset_in * inv, -1.0)]
    t_row = torch.zeros(dims + 1, 1, drones, dtype=dtype, device=device)
    t_row[dims] = 1.0
    rows.append(t_row)
    offsets.append(torch.zeros(1, drones, dtype=dtype, device=device))
    if box is not None:
        eye = torch.eye(dims + 1, dims, dtype=dtype, device=device)[:, :, None].expand(dims + 1, dims, drones)
        rows += [eye, -eye]
        offsets += [torch.full((dims, drones), lo, dtype=dtype, device=device),
                    torch.full((dims, drones), -hi, dtype=dtype, device=device)]
    a = torch.cat(rows, 1)  # (D + 1, L, P)
    c = torch.cat(offsets, 0)  # (L, P)

    # ball constraints R² − ‖x − centre‖² ≥ 0: the speed limit (without a box), the reach ball
    anchor = torch.zeros_like(x0) if box is None else torch.full_like(x0, 0.5 * (lo + hi))
    centres, radii_sq = [], []
    speed = torch.ones(drones, dtype=dtype, device=device)
    if speed_limit is not None:
        speed = (speed_limit.to(dtype) * inv).clamp(1e-3, 1.0)
    if box is None:
        centres.append(torch.zeros_like(x0))
        radii_sq.append(speed * speed)
    x = anchor
    if reach is not None:
        centre = _inside(reach.centre.to(dtype) * inv, None if box is None else (lo, hi), speed)
        radius = reach.radius.to(dtype) * inv
        centres.append(centre)
        radii_sq.append(radius * radius)
        gap = torch.linalg.vector_norm(anchor - centre, dim=0).clamp_min(_TINY)
        x = centre + torch.clamp(0.5 * radius / gap, max=0.5) * (anchor - centre)  # strictly inside both

    worst = ((offsets[0] - (normal_in * mask * x[:, None]).sum(0)) * mask).amax(0) if count else 0.0 * x[0]
    z = torch.cat([x, (worst.clamp_min(0.0) + 1.0)[None]])
    g = (a * z[:, None]).sum(0) - c
    lam = settings.barrier_start / g
    balls = [r2 - (x - ce).square().sum(0) for ce, r2 in zip(centres, radii_sq, strict=True)]
    lam_ball = [settings.barrier_start / q for q in balls]
    total = a.shape[1] + len(centres)
    weight, n = settings.slack_weight, dims + 1
    for _ in range(settings.iterations):
        x = z[:dims]
        g = ((a * z[:, None]).sum(0) - c).clamp_min(_TINY)
        arms = [x - ce for ce in centres]  # x − centre
        balls = [(r2 - r.square().sum(0)).clamp_min(_TINY) for r, r2 in zip(arms, radii_sq, strict=True)]
        gap = (lam * g).sum(0) + sum((lq * q for lq, q in zip(lam_ball, balls, strict=True)), torch.zeros_like(g[0]))
        mu = settings.centring * gap / total
        converged = mu < _MU_FLOOR  # such a drone stops moving: further steps only lose digits

        # Newton system in (x, t) with the multipliers eliminated:
        #   [∇²f + Σ 2λ_q I + Σ (λ/g) ∇g ∇gᵀ] Δz = −∇f + Σ (μ/g) ∇g
        scaled = a * (lam / g)
        hess = [[(scaled[i] * a[j]).sum(0) for j in range(i + 1)] for i in range(n)]
        curvature = 1.0 + 2.0 * sum(lam_ball, torch.zeros_like(mu))
        for d in range(dims):
            hess[d][d] = hess[d][d] + curvature
        pull = (a * (mu / g)).sum(1)  # Σ (μ/g) ∇g, (D + 1, P)
        rhs = [pull[d] - (x[d] - x0[d]) for d in range(dims)] + [pull[dims] - weight]
        for r, q, lq in zip(arms, balls, lam_ball, strict=True):
            w = 4.0 * lq / q  # ∇q = −2r
            for i in range(dims):
                rhs[i] = rhs[i] - (2.0 * mu / q) * r[i]
                for j in range(i + 1):
                    hess[i][j] = hess[i][j] + w * r[i] * r[j]
        matrix = [[hess[max(i, j)][min(i, j)] for j in range(n)] for i in range(n)]
        dz = torch.stack(_solve_spd(matrix, rhs))
        dx = dz[:dims]

        # multiplier steps, from λ·g = μ linearised
        dg = (a * dz[:, None]).sum(0)
        dlam = (mu - lam * g - lam * dg) / g
        dq = [-2.0 * (r * dx).sum(0) for r in arms]
        dlam_ball = [(mu - lq * q - lq * d) / q for lq, q, d in zip(lam_ball, balls, dq, strict=True)]

        # the longest step keeping g, the balls and every λ positive, then a fraction of it
        reach_len = _ratio_bound(g, dg).amin(0).minimum(_ratio_bound(lam, dlam).amin(0))
        length_sq = dx.square().sum(0).clamp_min(_TINY)
        for r, q, lq, dl in zip(arms, balls, lam_ball, dlam_ball, strict=True):
            along = (r * dx).sum(0)
            reach_len = torch.minimum(reach_len, (torch.sqrt(along * along + length_sq * q) - along) / length_sq)
            reach_len = torch.minimum(reach_len, _ratio_bound(lq, dl))
        alpha = (settings.boundary_fraction * reach_len).clamp_max(1.0)
        alpha = torch.where(converged | ~torch.isfinite(dz).all(0), 0.0, alpha)
        z = z + alpha * dz
        lam = lam + alpha * dlam
        lam_ball = [lq + alpha * dl for lq, dl in zip(lam_ball, dlam_ball, strict=True)]

    x = z[:dims]
    violation = torch.zeros_like(x[0])
    if count:
        violation = ((offset_in * inv - (normal_in * x[:, None]).sum(0)) * mask).amax(0).clamp_min(0.0)
    return Solution(command=(x * v_max).to(out_dtype), violation=(violation * v_max).to(out_dtype))


def _ratio_bound(value: torch.Tensor, change: torch.Tensor) -> torch.Tensor:
    """How far along ``change`` the positive ``value`` stays positive: −value/change where change < 0, else far."""
    falling = change < 0
    return torch.where(falling, -value / torch.where(falling, change, -1.0), _FAR)


def _inside(point: torch.Tensor, box: tuple[float, float] | None, radius: torch.Tensor,
            room: float = 1e-3) -> torch.Tensor:
    """``point`` (D, P) pulled strictly inside the ball of ``radius`` (P,) (or the box), ``room`` from its edge."""
    if box is not None:
        return point.clamp(box[0] + room, box[1] - room)
    norm = torch.linalg.vector_norm(point, dim=0)
    inner = radius * (1.0 - room)
    return point * (inner / torch.maximum(norm, inner))


def _solve_spd(matrix: list[list[torch.Tensor]], rhs: list[torch.Tensor]) -> list[torch.Tensor]:
    """Solve the symmetric positive-definite systems ``matrix`` · x = ``rhs``, one per drone, by Cholesky;
    every entry is a (P,) tensor."""
    n = len(rhs)
    low: list[list[torch.Tensor]] = [[] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = matrix[i][j]
            for k in range(j):
                acc = acc - low[i][k] * low[j][k]
            low[i].append(acc.clamp_min(_TINY).sqrt() if i == j else acc / low[j][j])
    y: list[torch.Tensor] = []
    for i in range(n):
        acc = rhs[i]
        for k in range(i):
            acc = acc - low[i][k] * y[k]
        y.append(acc / low[i][i])
    out: list[torch.Tensor] = list(y)
    for i in reversed(range(n)):
        acc = y[i]
        for k in range(i + 1, n):
            acc = acc - low[k][i] * out[k]
        out[i] = acc / low[i][i]
    return out
