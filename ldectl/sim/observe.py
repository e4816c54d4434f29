"""Geometry of one state and the observation built from it (SPEC §6).

:func:`measure` computes, once per step, every distance the step needs — drone–
drone squared distances, the nearest neighbours, drone–obstacle centre and
surface distances, the nearest sensed obstacles, the distance to the slots —
and the observation, the reward and the metrics all read that one
:class:`Geometry`.

Layout: geometry tensors put the environment dimension *last* (``(…, N, B)``),
so every element-wise operation runs over long contiguous rows and every
reduction over drones or obstacles is a sum of whole planes. On a CPU this is
several times faster than reducing over short trailing dimensions. Only the
observation (and what the step returns) is laid out ``(B, …)``.

Membership is inclusive: neighbour j is sensed when ‖p_j − p_i‖ ≤ r_sense,
obstacle k when its surface is: ‖c_k − p_i‖ − r_k ≤ r_sense. The K (M) nearest
are kept, nearest first (ties, and distances equal to about 1 part in 10⁵,
go to the lower index); unsensed or missing entries are zero with a False mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ldectl.sim.types import NEIGHBOUR_DIM, OBSTACLE_DIM, Observation

_I32_MAX = torch.iinfo(torch.int32).max
_BEYOND = 1e30  # added to values past the limit (finite in float32)
_BEYOND_KEY = int(torch.tensor(_BEYOND, dtype=torch.float32).view(torch.int32)) & ~0xFFFF  # below any key of such a value


@dataclass(frozen=True)
class SensingConfig:
    """Sensing radius, observation sizes and scales (from the scenario's drone and observation specs)."""

    sense_radius: float
    max_neighbours: int
    max_obstacles: int
    position_scale: float
    velocity_scale: float


@dataclass
class Geometry:
    """Distances of one state, environment dimension last. N drones, M obstacles (padding included).

    - ``position`` (3, N, B): coordinate planes of the drones
    - ``nearest`` (N, B): distance to the nearest other drone (None when N = 1)
    - ``near_idx`` (k, N, B) int32: the k nearest other drones, nearest first; ``near_seen``
      (k, N, B) bool: within r_sense (None when no neighbour is observed)
    - ``obstacle_dist`` (M, N, B): centre distance; ``obstacle_surface``: minus the radius,
      +inf for padding; ``obstacle_sensed`` (M, N, B) bool (all three None when M = 0)
    - ``obstacle_idx``, ``obstacle_seen`` (m, N, B): the m = min(M_max, M) nearest by surface
    - ``slot_dist`` (N, B): distance to the assigned slot
    """

    position: torch.Tensor
    nearest: torch.Tensor | None
    near_idx: torch.Tensor | None
    near_seen: torch.Tensor | None
    obstacle_dist: torch.Tensor | None
    obstacle_surface: torch.Tensor | None
    obstacle_sensed: torch.Tensor | None
    obstacle_idx: torch.Tensor | None
    obstacle_seen: torch.Tensor | None
    slot_dist: torch.Tensor


def nearest_first(values: torch.Tensor, beyond: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k smallest of ``values`` ``(C, …)`` along dim 0, smallest first, counting every entry
    flagged ``beyond`` (bool, same shape: out of range) after all the others: indices ``(k, …)``
    int32 and whether each is in range ``(k, …)`` bool.

    ``values`` must be non-negative (+inf allowed). Flagged values are pushed past
    every other; each value's float32 bit pattern (ordered like the
    value for non-negative floats) then has its lowest bits replaced by its index,
    giving unique int32 keys, and k rounds of a plane-wise minimum knock the chosen
    key out. Ties (and values within about 1 part in 10⁵) go to the lower index.
    torch.topk/sort over a short trailing dimension cost several times more on a
    CPU, and this is exact about ties on every device.
    """
    c = values.shape[0]
    bits = max(1, (c - 1).bit_length())
    low = (1 << bits) - 1
    index = torch.arange(c, device=values.device, dtype=torch.int32).reshape((c,) + (1,) * (values.dim() - 1))
    pushed = torch.add(values, beyond, alpha=_BEYOND).to(torch.float32)
    keys = pushed.view(torch.int32).bitwise_and(~low).bitwise_or_(index)
    chosen = torch.empty((k,) + tuple(values.shape[1:]), device=values.device, dtype=torch.int32)
    for r in range(k):  # over observation ranks (≤ K_max), each vectorised over all envs and drones
        torch.amin(keys, dim=0, out=chosen[r])
        if r + 1 < k:
            keys.scatter_(0, chosen[r : r + 1].bitwise_and(low).long(), _I32_MAX)
    seen = chosen < _BEYOND_KEY
    return chosen.bitwise_and_(low), seen


def planes(x: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) → (3, N, B) contiguous coordinate planes."""
    return x.permute(2, 1, 0).contiguous()


def measure(
    position: torch.Tensor,
    slot_planes: torch.Tensor,
    obstacle_position: torch.Tensor,
    obstacle_radius_t: torch.Tensor,
    obstacle_pad_t: torch.Tensor,
    self_inf: torch.Tensor,
    near_k: int,
    obstacle_k: int,
    sense_radius: float,
    radius_offset: float,
) -> Geometry:
    """Distances of the state ``position`` (B, N, 3).

    ``slot_planes`` (3, N, B); ``obstacle_position`` (B, M, 3); ``obstacle_radius_t`` and
    ``obstacle_pad_t`` (M, B): radii and 0 / +inf for real / padded obstacles;
    ``self_inf`` (N, N, 1): +inf on the diagonal; ``near_k``, ``obstacle_k``: how many
    nearest drones / obstacles to rank; ``radius_offset``: at least the largest radius
    (makes surface distances non-negative for ranking).
    """
    q = planes(position)
    n = q.shape[1]
    r_sq = sense_radius * sense_radius
    nearest = near_idx = near_seen = None
    if n > 1:
        d2 = None
        for c in range(3):
            dc = q[c][:, None, :] - q[c][None, :, :]  # [j, i, b] = p_j − p_i
            d2 = dc.square_() if d2 is None else d2.addcmul_(dc, dc)
        d2.add_(self_inf)
        nearest = torch.amin(d2, dim=0).sqrt_()
        if near_k > 0:
            near_idx, near_seen = nearest_first(d2, d2 > r_sq, near_k)
    obstacle_dist = obstacle_surface = obstacle_sensed = obstacle_idx = obstacle_seen = None
    m = obstacle_position.shape[1]
    if m > 0:
        o = planes(obstacle_position)
        od2 = None
        for c in range(3):
            dc = o[c][:, None, :] - q[c][None, :, :]  # [k, i, b] = c_k − p_i
            od2 = dc.square_() if od2 is None else od2.addcmul_(dc, dc)
        obstacle_dist = od2.sqrt_()
        obstacle_surface = (obstacle_dist - obstacle_radius_t[:, None, :]).add_(obstacle_pad_t[:, None, :])
        obstacle_sensed = obstacle_surface <= sense_radius
        if obstacle_k > 0:
            obstacle_idx, obstacle_seen = nearest_first(obstacle_surface + radius_offset, ~obstacle_sensed, obstacle_k)
    slot_d2 = None
    for c in range(3):
        dc = slot_planes[c] - q[c]
        slot_d2 = dc.square_() if slot_d2 is None else slot_d2.addcmul_(dc, dc)
    return Geometry(
        q, nearest, near_idx, near_seen, obstacle_dist, obstacle_surface, obstacle_sensed, obstacle_idx, obstacle_seen,
        slot_d2.sqrt_(),
    )


class ObservationBuilder:
    """Builds observations of B envs × N drones among M obstacles, reusing its row tables.

    Neighbour and obstacle entries are written as ``rows[j] − rows[i]`` of two
    row tables picked with ``index_select`` (``[p/s_p, v/s_v, …]`` minus
    ``[p_i/s_p, 0, …]``); an entry that is not sensed picks the all-zero last row
    of both, which masks it without a separate pass. On a CPU this beats
    broadcasting over the short trailing dimensions of the output several times.
    """

    def __init__(self, num_envs: int, num_agents: int, num_obstacles: int, cfg: SensingConfig, *,
                 device: torch.device, dtype: torch.dtype) -> None:
        b, n, m = num_envs, num_agents, num_obstacles
        self.b, self.n, self.m, self.cfg = b, n, m, cfg
        self.k = min(cfg.max_neighbours, n - 1)
        self.mo = min(cfg.max_obstacles, m)
        f = dict(device=device, dtype=dtype)
        i32 = dict(device=device, dtype=torch.int32)
        self.inv_p, self.inv_v = 1.0 / cfg.position_scale, 1.0 / cfg.velocity_scale
        # row tables, each with an all-zero last row: drones [p, v], obstacles [c, v, r],
        # observers [p, 0, …] in the width of either
        self.drone_rows = torch.zeros(b * n + 1, NEIGHBOUR_DIM, **f)
        self.obstacle_rows = torch.zeros(b * m + 1, OBSTACLE_DIM, **f)
        self.observer_rows = torch.zeros(b * n + 1, NEIGHBOUR_DIM, **f)
        self.observer_rows_o = torch.zeros(b * n + 1, OBSTACLE_DIM, **f)
        env = torch.arange(b, **i32)
        # row of candidate j of env b is j + offset[b]; minus the zero row so a mask multiply sends misses there
        self.drone_offset = (env * n - b * n).reshape(1, 1, b)
        self.obstacle_offset = (env * m - b * m).reshape(1, 1, b)
        observer = (env[:, None] * n + torch.arange(n, **i32)[None, :] - b * n)[:, :, None]  # (B, N, 1)
        self.observer_k = observer.expand(b, n, self.k).contiguous()
        self.observer_m = observer.expand(b, n, self.mo).contiguous()
        self._scratch: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def _pick(self, rows: torch.Tensor, observer_rows: torch.Tensor, idx: torch.Tensor, seen: torch.Tensor,
              mask: torch.Tensor, offset: torch.Tensor, observer: torch.Tensor, out: torch.Tensor) -> None:
        """out (B, N, k, F) ← rows[candidate] − observer_rows[observer], zero where not ``seen`` (k, N, B);
        ``mask`` is ``seen`` laid out (B, N, k)."""
        zero_row, zero_obs = rows.shape[0] - 1, observer_rows.shape[0] - 1
        target = (idx + offset).mul_(seen).add_(zero_row).permute(2, 1, 0).reshape(-1)
        source = (observer * mask).add_(zero_obs).reshape(-1)
        b, n, k, f = out.shape
        # picked rows go to buffers kept between steps: fresh multi-megabyte temporaries cost page faults
        picked, base = self._buffers(rows.shape[1], b * n * k, rows)
        torch.index_select(rows, 0, target, out=picked)
        torch.index_select(observer_rows, 0, source, out=base)
        torch.sub(picked.view(b, n, k, f), base.view(b, n, k, f), out=out)

    def _buffers(self, width: int, count: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (width, count)
        if key not in self._scratch:
            self._scratch[key] = (like.new_empty(count, width), like.new_empty(count, width))
        return self._scratch[key]

    def __call__(
        self,
        geo: Geometry,
        position: torch.Tensor,
        velocity: torch.Tensor,
        slots: torch.Tensor,
        goal: torch.Tensor,
        low: torch.Tensor,
        inv_extent: torch.Tensor,
        obstacle_position: torch.Tensor,
        obstacle_velocity: torch.Tensor,
        obstacle_radius: torch.Tensor,
    ) -> Observation:
        """The observation of the state ``position``, ``velocity`` (B, N, 3), slots (B, N, 3).

        ``inv_extent`` (3,): 2 / (high − low), so (p − low)·inv_extent − 1 lies in [−1, 1] inside Ω.
        Obstacles: centres and velocities (B, M, 3), radii (B, M).
        """
        b, n, _ = position.shape
        dev, dtype = position.device, position.dtype
        kmax, mmax = self.cfg.max_neighbours, self.cfg.max_obstacles
        inv_p, inv_v = self.inv_p, self.inv_v
        bn = b * n

        p_scaled = position * inv_p
        v_scaled = velocity * inv_v
        to_slot, to_goal = (slots - position).mul_(inv_p), (goal - position).mul_(inv_p)
        feats = torch.cat([v_scaled, to_slot, to_goal, (position - low).mul_(inv_extent).sub_(1.0)], dim=-1)

        k, m = self.k, self.mo
        if k > 0 or m > 0:
            p_flat = p_scaled.reshape(bn, 3)
        if k == kmax:
            neighbours = torch.empty(b, n, kmax, NEIGHBOUR_DIM, device=dev, dtype=dtype)
        else:
            neighbours = torch.zeros(b, n, kmax, NEIGHBOUR_DIM, device=dev, dtype=dtype)
        if k > 0:
            self.drone_rows[:bn, 0:3] = p_flat
            self.drone_rows[:bn, 3:6] = v_scaled.reshape(bn, 3)
            self.observer_rows[:bn, 0:3] = p_flat
        neighbour_mask = _mask(geo.near_seen, k, kmax, b, n, dev)
        if k > 0:
            self._pick(self.drone_rows, self.observer_rows, geo.near_idx, geo.near_seen, neighbour_mask[:, :, :k],
                       self.drone_offset, self.observer_k, neighbours[:, :, :k])

        if m == mmax:
            obstacles = torch.empty(b, n, mmax, OBSTACLE_DIM, device=dev, dtype=dtype)
        else:
            obstacles = torch.zeros(b, n, mmax, OBSTACLE_DIM, device=dev, dtype=dtype)
        if m > 0:
            bm = b * self.m
            torch.mul(obstacle_position.reshape(bm, 3), inv_p, out=self.obstacle_rows[:bm, 0:3])
            torch.mul(obstacle_velocity.reshape(bm, 3), inv_v, out=self.obstacle_rows[:bm, 3:6])
            torch.mul(obstacle_radius.reshape(bm), inv_p, out=self.obstacle_rows[:bm, 6])
            self.observer_rows_o[:bn, 0:3] = p_flat
        obstacle_mask = _mask(geo.obstacle_seen, m, mmax, b, n, dev)
        if m > 0:
            self._pick(self.obstacle_rows, self.observer_rows_o, geo.obstacle_idx, geo.obstacle_seen, obstacle_mask[:, :, :m],
                       self.obstacle_offset, self.observer_m, obstacles[:, :, :m])

        return Observation(feats, neighbours, neighbour_mask, obstacles, obstacle_mask)


def _mask(seen: torch.Tensor | None, k: int, kmax: int, b: int, n: int, device: torch.device) -> torch.Tensor:
    """(B, N, kmax) bool from ``seen`` (k, N, B), False-padded."""
    if k == kmax and k > 0:
        return seen.permute(2, 1, 0).contiguous()
    out = torch.zeros(b, n, kmax, device=device, dtype=torch.bool)
    if k > 0:
        out[:, :, :k] = seen.permute(2, 1, 0)
    return out
