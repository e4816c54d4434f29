"""``orca``: optimal reciprocal collision avoidance in 3-D (van den Berg et al. 2011), batched.

Each drone flies the velocity closest to its preferred one (``straight``'s
command) that lies in the speed limit and in one half-space per sensed
neighbour and obstacle. The half-spaces are those of RVO2-3D, written here for
tensors: with relative position p = p_other − p_i, relative velocity
v = v_i − v_other, combined radius R and time horizon τ,

- no collision now (‖p‖ > R): the velocity obstacle is the cone from the
  origin over the sphere (p/τ, R/τ). Let w = v − p/τ. If w points away from p
  and lies past the cut-off sphere's silhouette (w·p < 0 and (w·p)² > R²‖w‖²),
  the nearest boundary point is on the cut-off sphere: normal n = w/‖w‖ and
  u = (R/τ − ‖w‖)·n. Otherwise it is on the cone: with a = ‖p‖², b = p·v,
  c = ‖v‖² − ‖p × v‖²/(‖p‖² − R²) and t = (b + √(b² − ac))/a, ww = v − t·p,
  n = ww/‖ww‖ and u = (R·t − ‖ww‖)·n;
- collision now (‖p‖ ≤ R): the same with the cut-off sphere of τ = dt, so
  the pair separates within one step: w = v − p/dt, n = w/‖w‖, u = (R/dt − ‖w‖)·n.

The half-space is n·v′ ≥ n·(v_i + ρ·u): a neighbour takes the share
ρ = ``responsibility`` (½ in ORCA, the other drone does the rest), an obstacle
(a sphere that does not react) the whole of u, with its own horizon. Where
the relative velocity lies exactly on the cone's axis (a dead head-on or
collision course) ``ww`` vanishes and the boundary point is not unique; we
take n = the horizontal perpendicular p × ẑ/‖p × ẑ‖ (p × x̂ for a vertical p),
which two drones compute with opposite signs, so both turn the same way
relative to their heading and pass each other (ours; RVO2 divides by zero there).

The linear program is solved, all drones at once, by
:func:`~ldectl.algos.velocity_qp.solve_velocities` (the ``controllers.orca.solver``
settings); when the half-spaces cannot all hold it minimises the largest
penetration first, as RVO2's ``linearProgram4`` does, then the distance to the
preferred velocity. Under an acceleration limit the velocities one step can
reach are a constraint too (ours: ORCA itself assumes any velocity is reachable).
"""

from __future__ import annotations

import torch

from ldectl.algos.cbf import solve_commands
from ldectl.algos.control_base import ScenarioScales, Sensed, arrive, command_space
from ldectl.sim.types import Observation
from ldectl.specs.controllers import OrcaSpec

_DEGENERATE = 1e-9  # squared length below which a direction is not defined


def orca_halfspace(relative_position: torch.Tensor, relative_velocity: torch.Tensor, radius: torch.Tensor | float,
                   horizon: float, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The ORCA plane's normal n and the change u (both (..., 3)) for relative positions p = p_other − p_i and
    velocities v = v_i − v_other (..., 3), combined radii (...) and a time horizon (see the module docstring)."""
    p, v = relative_position, relative_velocity
    dist_sq = (p * p).sum(-1)
    radius = torch.as_tensor(radius, dtype=p.dtype, device=p.device).expand_as(dist_sq)
    radius_sq = radius * radius
    side = _side(p)

    # no collision: cut-off sphere or cone
    w = v - p / horizon
    w_len_sq = (w * w).sum(-1)
    along = (w * p).sum(-1)
    on_cutoff = (along < 0) & (along * along > radius_sq * w_len_sq)
    w_len = w_len_sq.sqrt()
    n_cut = _unit(w, w_len_sq, side)
    u_cut = (radius / horizon - w_len)[..., None] * n_cut

    a = dist_sq.clamp_min(_DEGENERATE)
    b = (p * v).sum(-1)
    cross_sq = torch.linalg.cross(p, v, dim=-1).square().sum(-1)
    c = (v * v).sum(-1) - cross_sq / (dist_sq - radius_sq).clamp_min(_DEGENERATE)
    t = (b + (b * b - a * c).clamp_min(0.0).sqrt()) / a
    ww = v - t[..., None] * p
    ww_len_sq = (ww * ww).sum(-1)
    n_cone = _unit(ww, ww_len_sq, side)
    u_cone = (radius * t - ww_len_sq.sqrt())[..., None] * n_cone

    # collision now: separate within one step
    wc = v - p / dt
    wc_len_sq = (wc * wc).sum(-1)
    n_col = _unit(wc, wc_len_sq, side)
    u_col = (radius / dt - wc_len_sq.sqrt())[..., None] * n_col

    colliding = (dist_sq <= radius_sq)[..., None]
    cutoff = on_cutoff[..., None]
    normal = torch.where(colliding, n_col, torch.where(cutoff, n_cut, n_cone))
    change = torch.where(colliding, u_col, torch.where(cutoff, u_cut, u_cone))
    return normal, change


def _unit(vector: torch.Tensor, length_sq: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """``vector`` (..., 3) over its length, or ``fallback`` where it has (almost) none."""
    defined = (length_sq > _DEGENERATE)[..., None]
    return torch.where(defined, vector / length_sq.clamp_min(_DEGENERATE).sqrt()[..., None], fallback)


def _side(p: torch.Tensor) -> torch.Tensor:
    """The unit horizontal perpendicular p × ẑ (p × x̂ where p is vertical), (..., 3)."""
    up = torch.zeros_like(p)
    up[..., 2] = 1.0
    east = torch.zeros_like(p)
    east[..., 0] = 1.0
    side = torch.linalg.cross(p, up, dim=-1)
    side_sq = (side * side).sum(-1, keepdim=True)
    other = torch.linalg.cross(p, east, dim=-1)
    side = torch.where(side_sq > _DEGENERATE, side, other)
    return side / side.norm(dim=-1, keepdim=True).clamp_min(_DEGENERATE)


class OrcaController:
    """``orca``: ORCA half-spaces over ``straight``'s preferred velocity, solved per drone (see the module)."""

    name = "orca"

    def __init__(self, scenario, spec: OrcaSpec | None = None) -> None:  # type: ignore[no-untyped-def]
        self.scales = ScenarioScales.from_scenario(scenario)
        self.spec = spec or scenario.controllers.orca
        self.last_violation: torch.Tensor | None = None
        """(B, N) m/s: the largest penetration the last call left (0 where every half-space held)."""

    def halfspaces(self, sensed: Sensed) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """ORCA half-spaces n·u ≥ b on each drone's command: normals (B, N, C, 3), bounds (B, N, C), masks
        (B, N, C) bool, neighbours first (C = K + M)."""
        s, spec = self.scales, self.spec
        v = sensed.velocity[..., None, :]
        n_nb, u_nb = orca_halfspace(sensed.neighbour_offset, v - sensed.neighbour_velocity,
                                    s.collision_distance + spec.neighbour_margin, spec.time_horizon, s.dt)
        b_nb = (n_nb * (v + spec.responsibility * u_nb)).sum(-1)
        combined = sensed.obstacle_radius + s.body_radius + spec.obstacle_margin
        n_ob, u_ob = orca_halfspace(sensed.obstacle_offset, v - sensed.obstacle_velocity, combined,
                                    spec.obstacle_time_horizon, s.dt)
        b_ob = (n_ob * (v + u_ob)).sum(-1)
        normal = torch.cat([n_nb, n_ob], dim=-2)
        bound = command_space(normal, torch.cat([b_nb, b_ob], dim=-1), v, s)
        return normal, bound, torch.cat([sensed.neighbour_mask, sensed.obstacle_mask], dim=-1)

    def __call__(self, obs: Observation) -> torch.Tensor:
        s = self.scales
        sensed = Sensed.from_observation(obs, s)
        preferred = arrive(sensed.to_slot, sensed.velocity, s)[..., : s.action_dims]
        normal, bound, mask = self.halfspaces(sensed)
        command, violation = solve_commands(preferred, sensed.velocity, normal, bound, mask, s, self.spec.solver)
        self.last_violation = violation
        return command
