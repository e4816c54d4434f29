"""Geometry of one state and the observation built from it (docs/task.md#sensing-and-observations).

:class:`Measurer` computes, once per step, every distance the step needs — drone–
drone squared distances, the nearest neighbours, drone–obstacle centre and
surface distances, the nearest sensed obstacles, the distance to the slots —
and the observation, the reward and the metrics all read that one
:class:`Geometry`.

Layout: geometry tensors put the environment dimension *last* (``(…, N, B)``),
so every element-wise operation runs over long contiguous rows and every
reduction over drones or obstacles is a sum of whole planes. On a CPU this is
several times faster than reducing over short trailing dimensions. Only the
observation (and what the step returns) is laid out ``(B, …)``.

Flags inside the step are float 0/1 tensors, not bools: on CPUs a comparison
that writes floats, and products of 0/1 floats, are vectorised, while bool
results, bool conversions and ``torch.where`` are several times slower.

Membership is inclusive: neighbour j is sensed when ‖p_j − p_i‖ ≤ r_sense,
obstacle k when its surface is: ‖c_k − p_i‖ − r_k ≤ r_sense. The K (M) nearest
are kept, nearest first (ties, and distances equal to about 1 part in 10⁵,
go to the lower index); unsensed or missing entries are zero with a False mask.

Ranking: each candidate gets a unique int32 key, the float32 bit pattern of its
distance (ordered like the value for non-negative floats) with its lowest bits
replaced by its index, and every key of an unsensed candidate pushed past all
sensed ones. For a handful of candidates a sorting network of plane-wise
``minimum``/``maximum`` sorts them (pruned to the comparators the first K ranks
need); for many, :func:`nearest_first` takes K rounds of a plane-wise minimum.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import torch

from ldectl.sim.types import NEIGHBOUR_DIM, OBSTACLE_DIM, Observation

_I32_MAX = torch.iinfo(torch.int32).max
_BEYOND = 1e30  # added to values past the limit (finite in float32)
_BEYOND_KEY = int(torch.tensor(_BEYOND, dtype=torch.float32).view(torch.int32)) & ~0xFFFF  # below any key of such a value
_MAX_NETWORK = 64  # comparators: above this, rank with K rounds of a plane-wise minimum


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
    - ``near_key`` (N, K_max, B) int32: ranked neighbour keys (None when no neighbour is observed)
    - ``obstacle_dist`` (M, N, B): centre distance; ``obstacle_surface``: minus the radius,
      +inf for padding; ``obstacle_sensed`` (M, N, B) float 0/1 (all three None when M = 0)
    - ``obstacle_key`` (N, M_max, B) int32: ranked obstacle keys (None when no obstacle is observed)
    - ``slot_dist`` (N, B): distance to the assigned slot
    """

    position: torch.Tensor
    nearest: torch.Tensor | None
    near_key: torch.Tensor | None
    obstacle_dist: torch.Tensor | None
    obstacle_surface: torch.Tensor | None
    obstacle_sensed: torch.Tensor | None
    obstacle_key: torch.Tensor | None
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


@cache
def sorting_network(n: int, k: int) -> tuple[tuple[int, int], ...]:
    """Comparators (a, b), a < b, of Batcher's odd-even merge sort of ``n`` items that the
    ``k`` smallest outputs depend on (after each comparator position a holds the smaller)."""
    pairs: list[tuple[int, int]] = []
    p = 1
    while p < n:
        step = p
        while step >= 1:
            for j in range(step % p, n - step, 2 * step):
                for i in range(min(step, n - j - step)):
                    if (i + j) // (2 * p) == (i + j + step) // (2 * p):
                        pairs.append((i + j, i + j + step))
            step //= 2
        p *= 2
    needed, kept = set(range(k)), []
    for a, b in reversed(pairs):
        if a in needed or b in needed:
            kept.append((a, b))
            needed |= {a, b}
    return tuple(reversed(kept))


class _Ranker:
    """Ranks C candidates of each of N observers in B envs (candidate planes ``(C, N, B)``) and
    decodes the ranks into rows of a feature table.

    Keys: the float32 bits of the value with the low ``bits`` bits replaced by the candidate's
    index ``code`` (C, N or 1, 1), OR-ed with ``limit`` (all high bits) when out of range.
    Ranks ``k`` = min(C, K_max), padded to ``K_max`` with out-of-range keys.
    Decoding: candidate ``j`` of a sensed key → row ``hit_base[b] + j``; any other → row
    ``miss_row[b, i]`` (the observer's own all-zero-after-subtraction row).
    """

    def __init__(self, c: int, n: int, b: int, kmax: int, code: torch.Tensor, index_range: int,
                 hit_base: torch.Tensor, miss_row: torch.Tensor) -> None:
        dev = code.device
        self.c, self.n, self.b, self.kmax = c, n, b, kmax
        self.k = min(c, kmax)
        bits = max(1, (index_range - 1).bit_length())
        self.low = (1 << bits) - 1
        self.limit = _I32_MAX & ~self.low  # every key at or above it is out of range
        self.code = code
        self.pad = torch.full((n, b), self.limit, dtype=torch.int32, device=dev)
        pairs = sorting_network(c, self.k)
        self.pairs = pairs if len(pairs) <= _MAX_NETWORK else None
        # decoding constants, (B, N, K_max) (full size: broadcasting over a short last dimension is slow):
        # row = miss + ((j + hit − miss) & seen)
        miss = miss_row.to(torch.int32).reshape(b, n, 1)
        self.miss = miss.expand(b, n, kmax).contiguous()
        self.shift = (hit_base.to(torch.int32).reshape(b, 1, 1) - miss).expand(b, n, kmax).contiguous()

    def keys(self, values: torch.Tensor, margin: torch.Tensor) -> torch.Tensor:
        """Keys (C, N, B) of ``values`` (non-negative); out of range where ``margin`` < 0."""
        v32 = values if values.dtype == torch.float32 else values.to(torch.float32)
        key = v32.view(torch.int32).bitwise_and(~self.low).bitwise_or_(self.code)
        if margin.dtype == torch.float32:
            out = margin.view(torch.int32).bitwise_right_shift(31)
        else:
            out = margin.view(torch.int64).bitwise_right_shift(63).to(torch.int32)
        return key.bitwise_or_(out.bitwise_and_(self.limit))

    def rank(self, key: torch.Tensor) -> torch.Tensor:
        """(N, K_max, B) int32 keys of ranks 0… (nearest first)."""
        k = self.k
        if self.pairs is not None:
            p = list(key.unbind(0))
            for a, b in self.pairs:
                p[a], p[b] = torch.minimum(p[a], p[b]), torch.maximum(p[a], p[b])
            ranked = p[:k]
        else:
            ranked = []
            work = key.clone()
            for r in range(k):
                m = torch.amin(work, dim=0)
                ranked.append(m)
                if r + 1 < k:
                    # the candidate's position along dim 0 is not its code here: find it by equality
                    work.masked_fill_(work == m, _I32_MAX)
        ranked = ranked + [self.pad] * (self.kmax - k)
        return torch.stack(ranked, dim=1)

    def decode(self, ranked: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Table rows (B·N·K_max,) int32 and the mask (B, N, K_max) bool of ranked keys (N, K_max, B)."""
        n, kmax, b = ranked.shape
        key = ranked.view(n * kmax, b).t().contiguous().view(b, n, kmax)
        seen = (key - self.limit).bitwise_right_shift_(31)  # −1 sensed, 0 not
        rows = key.bitwise_and_(self.low).add_(self.shift).bitwise_and_(seen).add_(self.miss)
        mask = seen.neg_().to(torch.uint8).view(torch.bool)
        return rows.view(-1), mask


class Measurer:
    """Geometry of B envs × N drones among M obstacles; holds the constants of the ranking."""

    def __init__(self, num_envs: int, num_agents: int, num_obstacles: int, cfg: SensingConfig, radius_offset: float,
                 *, device: torch.device, dtype: torch.dtype) -> None:
        b, n, m = num_envs, num_agents, num_obstacles
        self.b, self.n, self.m, self.cfg = b, n, m, cfg
        self.radius_offset = radius_offset
        self.r_sq = cfg.sense_radius * cfg.sense_radius
        i32 = dict(device=device, dtype=torch.int32)
        env = torch.arange(b, **i32)
        observer = torch.arange(n, **i32)
        # drone table: rows [0, BN) hold drone j of env b at b·N + j; rows [BN, 2BN) the observers
        self.near: _Ranker | None = None
        if n > 1 and cfg.max_neighbours > 0:
            s = torch.arange(1, n, **i32)[:, None]
            code = ((observer[None, :] + s) % n)[:, :, None]  # candidate s of observer i: drone (i + s) mod N
            miss = b * n + env[:, None] * n + observer[None, :]
            self.near = _Ranker(n - 1, n, b, cfg.max_neighbours, code.contiguous(), n, env * n, miss)
        # obstacle table: rows [0, BM) hold obstacle k of env b at b·M + k; rows [BM, BM + BN) the observers
        self.obstacle: _Ranker | None = None
        if m > 0 and cfg.max_obstacles > 0:
            code = torch.arange(m, **i32)[:, None, None]
            miss = b * m + env[:, None] * n + observer[None, :]
            self.obstacle = _Ranker(m, n, b, cfg.max_obstacles, code, m, env * m, miss)
        f = dict(device=device, dtype=dtype)
        self._cand = torch.empty(3, 2 * n - 1, b, **f)  # drone planes, then the first N − 1 again

    def __call__(self, position: torch.Tensor, slot_planes: torch.Tensor, obstacle_planes: torch.Tensor | None,
                 obstacle_radius_t: torch.Tensor, obstacle_pad_t: torch.Tensor) -> Geometry:
        """Distances of the state ``position`` (B, N, 3) (any strides).

        ``slot_planes`` (3, N, B); ``obstacle_planes`` (3, M, B) centres (None when M = 0);
        ``obstacle_radius_t`` and ``obstacle_pad_t`` (M, B): radii and 0 / +inf for real / padded obstacles.
        """
        n, b = self.n, self.b
        cand = self._cand
        q = cand[:, :n]
        q.copy_(position.permute(2, 1, 0))
        nearest = near_key = None
        if n > 1:
            cand[:, n:].copy_(cand[:, : n - 1])
            d2 = None
            for c in range(3):
                plane = cand[c]
                others = plane.as_strided((n - 1, n, b), (b, b, 1), plane.storage_offset() + b)  # [s, i] = drone (i+s) mod N
                dc = others - plane[:n]
                d2 = dc.square_() if d2 is None else d2.addcmul_(dc, dc)
            nearest = torch.amin(d2, dim=0).sqrt_()
            if self.near is not None:
                near_key = self.near.rank(self.near.keys(d2, torch.rsub(d2, self.r_sq)))
        obstacle_dist = obstacle_surface = obstacle_sensed = obstacle_key = None
        if obstacle_planes is not None and self.m > 0:
            o = obstacle_planes
            od2 = None
            for c in range(3):
                dc = o[c][:, None, :] - q[c][None, :, :]  # [k, i, b] = c_k − p_i
                od2 = dc.square_() if od2 is None else od2.addcmul_(dc, dc)
            obstacle_dist = od2.sqrt_()
            obstacle_surface = (obstacle_dist - obstacle_radius_t[:, None, :]).add_(obstacle_pad_t[:, None, :])
            r = self.cfg.sense_radius
            obstacle_sensed = torch.le(obstacle_surface, r, out=torch.empty_like(obstacle_surface))
            if self.obstacle is not None:
                ranker = self.obstacle
                key = ranker.keys(obstacle_surface + self.radius_offset, torch.rsub(obstacle_surface, r))
                obstacle_key = ranker.rank(key)
        slot_d2 = None
        for c in range(3):
            dc = slot_planes[c] - q[c]
            slot_d2 = dc.square_() if slot_d2 is None else slot_d2.addcmul_(dc, dc)
        return Geometry(q, nearest, near_key, obstacle_dist, obstacle_surface, obstacle_sensed, obstacle_key,
                        slot_d2.sqrt_())


class ObservationBuilder:
    """Builds observations of B envs × N drones among M obstacles.

    Neighbour and obstacle entries are rows of a table picked with one
    ``index_select`` (drones ``[p/s_p, v/s_v]``, obstacles ``[c/s_p, v/s_v, r/s_p]``,
    and per observer ``[p_i/s_p, 0, …]``), then the observer's ``[p_i/s_p, 0, …]`` is
    subtracted from every entry by one matrix product. An entry that is not sensed
    picks the observer's own row, so the subtraction leaves exact zeros: no masking
    pass. The products only multiply by 0, 1 and −1, so they are exact.
    """

    def __init__(self, measurer: Measurer, *, device: torch.device, dtype: torch.dtype) -> None:
        b, n, m, cfg = measurer.b, measurer.n, measurer.m, measurer.cfg
        self.b, self.n, self.m, self.cfg = b, n, m, cfg
        self.measurer = measurer
        f = dict(device=device, dtype=dtype)
        self.inv_p, self.inv_v = 1.0 / cfg.position_scale, 1.0 / cfg.velocity_scale
        kmax, mmax = cfg.max_neighbours, cfg.max_obstacles
        ip, iv = self.inv_p, self.inv_v
        # state rows [p, v] (B·N, 6) @ scale → drone rows [p/s_p, v/s_v]; observer rows [p/s_p, 0]
        self.scale_drone = torch.diag(torch.tensor([ip, ip, ip, iv, iv, iv], **f))
        self.scale_observer = torch.zeros(6, NEIGHBOUR_DIM, **f)
        self.scale_observer[:3, :3] = torch.eye(3, **f) * ip
        self.scale_observer_o = torch.zeros(6, OBSTACLE_DIM, **f)
        self.scale_observer_o[:3, :3] = torch.eye(3, **f) * ip
        # −(observer position) into the position columns of every entry
        self.minus_n = torch.zeros(NEIGHBOUR_DIM, kmax * NEIGHBOUR_DIM, **f)
        for r in range(kmax):
            for c in range(3):
                self.minus_n[c, r * NEIGHBOUR_DIM + c] = -1.0
        self.minus_o = torch.zeros(OBSTACLE_DIM, mmax * OBSTACLE_DIM, **f)
        for r in range(mmax):
            for c in range(3):
                self.minus_o[c, r * OBSTACLE_DIM + c] = -1.0
        self.drone_rows = torch.zeros(2 * b * n, NEIGHBOUR_DIM, **f)
        self.self_planes = torch.empty(12, b, n, **f)
        self.position_planes = torch.empty(3, b, n, **f)
        self.self_scale: torch.Tensor | None = None
        self.self_scale_key: torch.Tensor | None = None
        self.obstacle_rows = torch.zeros(b * m + b * n, OBSTACLE_DIM, **f)
        self._obstacles_stale = True

    def obstacles_changed(self) -> None:
        """Obstacle centres, velocities or radii changed: rebuild their rows on the next call."""
        self._obstacles_stale = True

    def __call__(
        self,
        geo: Geometry,
        state: torch.Tensor,
        slot_planes: torch.Tensor,
        goal: torch.Tensor,
        low: torch.Tensor,
        inv_extent: torch.Tensor,
        obstacle_position: torch.Tensor,
        obstacle_velocity: torch.Tensor,
        obstacle_radius: torch.Tensor,
    ) -> Observation:
        """The observation of ``state`` (B, N, 6) [position, velocity]; ``slot_planes`` (3, B, N).

        ``inv_extent`` (3,): 2 / (high − low), so (p − low)·inv_extent − 1 lies in [−1, 1] inside Ω.
        Obstacles: centres and velocities (B, M, 3), radii (B, M).
        """
        b, n = self.b, self.n
        bn = b * n
        dev, dtype = state.device, state.dtype
        kmax, mmax = self.cfg.max_neighbours, self.cfg.max_obstacles
        inv_p, inv_v = self.inv_p, self.inv_v
        rows = state.view(bn, 6)

        # self features: the unscaled parts as planes (12, B, N), then one product with the diagonal of
        # scales writes them as rows (B·N, 12) (transposing for free); the −1 of the scaled position last
        d = self.self_planes
        p = self.position_planes
        p.copy_(state[..., :3].permute(2, 0, 1))
        d[0:3].copy_(state[..., 3:].permute(2, 0, 1))
        torch.sub(slot_planes, p, out=d[3:6])
        torch.sub(goal.reshape(3, 1, 1), p, out=d[6:9])
        torch.sub(p, low.reshape(3, 1, 1), out=d[9:12])
        if self.self_scale is None or self.self_scale_key is not inv_extent:
            w = torch.cat([torch.full((3,), inv_v, device=dev, dtype=dtype), torch.full((6,), inv_p, device=dev, dtype=dtype),
                           inv_extent.to(device=dev, dtype=dtype)])
            self.self_scale, self.self_scale_key = torch.diag(w), inv_extent
        feats = torch.mm(d.view(12, bn).t(), self.self_scale).view(b, n, 12)
        feats[..., 9:12].sub_(1.0)

        near = self.measurer.near
        if near is not None:
            table = self.drone_rows
            torch.mm(rows, self.scale_drone, out=table[:bn])
            torch.mm(rows, self.scale_observer, out=table[bn:])
            target, neighbour_mask = near.decode(geo.near_key)
            neighbours = torch.empty(b, n, kmax, NEIGHBOUR_DIM, device=dev, dtype=dtype)
            flat = neighbours.view(-1, NEIGHBOUR_DIM)
            if dtype == torch.float32:  # copy rows of 6 floats as 3 int64: fewer, wider elements
                torch.index_select(table.view(torch.int64), 0, target, out=flat.view(torch.int64))
            else:
                torch.index_select(table, 0, target, out=flat)
            neighbours.view(bn, -1).addmm_(table[bn:], self.minus_n)
        else:
            neighbours = torch.zeros(b, n, kmax, NEIGHBOUR_DIM, device=dev, dtype=dtype)
            neighbour_mask = torch.zeros(b, n, kmax, device=dev, dtype=torch.bool)

        ranker = self.measurer.obstacle
        if ranker is not None:
            bm = b * self.m
            table = self.obstacle_rows
            if self._obstacles_stale:
                ob = table[:bm]
                torch.mul(obstacle_position.reshape(bm, 3), inv_p, out=ob[:, 0:3])
                torch.mul(obstacle_velocity.reshape(bm, 3), inv_v, out=ob[:, 3:6])
                torch.mul(obstacle_radius.reshape(bm), inv_p, out=ob[:, 6])
                self._obstacles_stale = False
            observers = table[bm:]
            torch.mm(rows, self.scale_observer_o, out=observers)
            target, obstacle_mask = ranker.decode(geo.obstacle_key)
            obstacles = torch.index_select(table, 0, target).view(b, n, mmax, OBSTACLE_DIM)
            obstacles.view(bn, -1).addmm_(observers, self.minus_o)
        else:
            obstacles = torch.zeros(b, n, mmax, OBSTACLE_DIM, device=dev, dtype=dtype)
            obstacle_mask = torch.zeros(b, n, mmax, device=dev, dtype=torch.bool)

        return Observation(feats, neighbours, neighbour_mask, obstacles, obstacle_mask)
