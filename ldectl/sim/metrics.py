"""Per-episode metrics of docs/metrics.md, accumulated inside the batched step.

:class:`EpisodeRecorder` keeps one set of accumulators per environment
(tensors with the environment dimension last, like the step's
:class:`~ldectl.sim.observe.Geometry`) and updates them from the quantities
the step has already computed (distances, velocities, rewards), so metrics
cost a few element-wise operations per step and no host synchronisation.
:meth:`EpisodeRecorder.finished` turns them into per-episode values.

Conventions (ours where docs/metrics.md is silent):

- Metrics cover the states after each step (t = dt, 2·dt, …); the spawn state
  is not a collision or an encounter.
- Once an environment's episode has ended its accumulators freeze, so
  stepping a finished environment (before the caller resets it) changes no
  metric.
- Energy integrates ``P(v)·dt`` over the steps up to and including the one in
  which the drone first comes within ε of its slot (all steps if it never
  does); the velocity of a step is the one commanded for it.
- An encounter of drone i with obstacle k starts at the step in which k's
  surface comes within r_sense of drone i (it was not sensed in the previous
  state) while i has not yet arrived; the reference direction is i's velocity
  in that step. It is answered at the first later step whose velocity differs
  in direction by more than ``response_angle_deg``, or that starts from or comes
  to a stop (speed ≤ ``STOP_SPEED``); response time = steps between the two · dt.
  An obstacle re-entering while its encounter is pending does not start a new one.
"""

from __future__ import annotations

import math

import torch

from ldectl.sim.energy import PowerModel
from ldectl.sim.observe import Geometry

# Per-episode keys, docs/metrics.md (in that order); `steps` and `seed` come along in every record.
METRIC_KEYS: tuple[str, ...] = (
    "collision_rate",
    "drone_collision_rate",
    "obstacle_collision_rate",
    "episode_collision",
    "completion_rate",
    "mission_success",
    "timeout_rate",
    "flight_time_s",
    "arrival_time_s",
    "energy_kj",
    "swarm_energy_kj",
    "response_time_s",
    "unanswered_encounters",
    "formation_error_m",
    "min_separation_m",
    "min_clearance_m",
    "path_length_m",
    "boundary_violation_rate",
    "episode_reward",
)
RECORD_KEYS: tuple[str, ...] = METRIC_KEYS + ("steps", "seed")
# Name of each per-episode key once averaged over episodes.
AGGREGATE_NAMES: dict[str, str] = {
    k: {"episode_collision": "episode_collision_rate", "mission_success": "mission_success_rate"}.get(k, k) for k in METRIC_KEYS
}

STOP_SPEED = 1e-6  # m/s: below this a drone has no direction (a start or a stop counts as a response)


class EpisodeRecorder:
    """Accumulators of B episodes of N drones among M obstacles, environment dimension last
    (per-drone state (N, B), per drone–obstacle pair (M, N, B)) like :class:`~ldectl.sim.observe.Geometry`.

    Flags (collisions, arrival, pending encounters, …) are float 0/1 tensors: on a CPU their
    products are vectorised where bool logic with comparisons and ``torch.where`` is not.
    """

    def __init__(
        self,
        num_envs: int,
        num_agents: int,
        num_obstacles: int,
        *,
        dt: float,
        collision_distance: float,
        body_radius: float,
        power: PowerModel,
        response_angle_deg: float,
        device: torch.device,
        dtype: torch.dtype,
    ) -> None:
        b, n, m = num_envs, num_agents, num_obstacles
        f = dict(device=device, dtype=dtype)
        self.dt, self.collision_distance, self.body_radius = dt, collision_distance, body_radius
        self.power = power
        self.cos_response = math.cos(math.radians(response_angle_deg))
        self.hit_drone_f = torch.zeros(n, b, **f)
        self.hit_obstacle_f = torch.zeros(n, b, **f)
        self.arrived_f = torch.zeros(n, b, **f)
        self.left_airspace_f = torch.zeros(n, b, **f)
        self.first_arrival_sum = torch.zeros(n, b, **f)  # the time of the one step that arrives (0 before)
        self.energy_j = torch.zeros(n, b, **f)
        self.path_m = torch.zeros(n, b, **f)
        self.min_separation = torch.full((b,), math.inf, **f)
        self.min_clearance = torch.full((b,), math.inf, **f)
        self.formation_error = torch.zeros(b, **f)
        self.episode_reward = torch.zeros(b, **f)
        self.steps = torch.zeros(b, dtype=torch.int64, device=device)
        self.response_sum_s = torch.zeros(n, b, **f)
        self.answered = torch.zeros(n, b, **f)
        self.sensed_prev = torch.zeros(m, n, b, **f)
        self.pending_f = torch.zeros(m, n, b, **f)
        self.encounter_step = torch.zeros(m, n, b, **f)
        self.ref_velocity = torch.zeros(3, m, n, b, **f)
        self.ref_speed = torch.zeros(m, n, b, **f)
        self.touch_radius = torch.zeros(m, 1, b, **f)  # r_k + r_d: touching below this centre distance
        self._flag = torch.empty(n, b, **f)
        self._pair_flag = torch.empty(m, n, b, **f)

    @property
    def arrived(self) -> torch.Tensor:
        """(N, B) bool: drones that have been within ε of their slot this episode."""
        return self.arrived_f > 0.5

    def reset(self, ids: torch.Tensor, sensed: torch.Tensor, obstacle_radius_t: torch.Tensor) -> None:
        """Clear environments ``ids`` (k,); ``sensed`` (M, N, k): obstacles in range at the spawn;
        ``obstacle_radius_t`` (M, B) every env's radii."""
        for t in (self.hit_drone_f, self.hit_obstacle_f, self.arrived_f, self.left_airspace_f, self.pending_f,
                  self.first_arrival_sum, self.energy_j, self.path_m, self.formation_error, self.episode_reward,
                  self.steps, self.response_sum_s, self.answered, self.encounter_step, self.ref_velocity,
                  self.ref_speed):
            t[..., ids] = 0
        self.min_separation[ids] = math.inf
        self.min_clearance[ids] = math.inf
        self.sensed_prev[..., ids] = sensed.to(self.sensed_prev.dtype)
        torch.add(obstacle_radius_t[:, None, :], self.body_radius, out=self.touch_radius)

    def update(
        self,
        *,
        live: torch.Tensor,
        live_f: torch.Tensor,
        step_f: torch.Tensor,
        time: torch.Tensor,
        velocity: torch.Tensor,
        geo: Geometry,
        at_slot: torch.Tensor,
        outside: torch.Tensor,
        team_reward: torch.Tensor,
        active: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> None:
        """Fold one step into the accumulators of the environments still running.

        ``live`` (B,) bool and ``live_f`` the same as 0/1 floats; ``step_f`` (B,) steps and ``time`` (B,)
        seconds after the step; ``velocity`` (3, N, B) planes; ``geo`` the step's geometry;
        ``at_slot``, ``outside`` (N, B) float 0/1; ``team_reward`` (B,); ``active``: in a padded world the real
        drones (N, B) float 0/1 and 1 / their count (B,) (padded drones then never fly, arrive or separate).
        """
        flag = self._flag
        if geo.nearest is not None:
            torch.lt(geo.nearest, self.collision_distance, out=flag)
            torch.maximum(self.hit_drone_f, flag.mul_(live_f), out=self.hit_drone_f)
            nearest = geo.nearest if active is None else torch.where(active[0] > 0.5, geo.nearest, math.inf)
            sep = torch.where(live, nearest.amin(0), math.inf)
            torch.minimum(self.min_separation, sep, out=self.min_separation)
        if geo.obstacle_dist is not None:
            touching = torch.lt(geo.obstacle_dist, self.touch_radius, out=self._pair_flag).amax(0)
            torch.maximum(self.hit_obstacle_f, touching.mul_(live_f), out=self.hit_obstacle_f)
            clear = torch.where(live, geo.obstacle_surface.amin((0, 1)), math.inf)
            torch.minimum(self.min_clearance, clear, out=self.min_clearance)
        vx, vy, vz = velocity[0], velocity[1], velocity[2]
        horizontal_sq = (vx * vx).addcmul_(vy, vy)
        speed = horizontal_sq.addcmul(vz, vz).sqrt_()
        flying = torch.rsub(self.arrived_f, 1.0).mul_(live_f)  # still on its way before this step
        if active is not None:
            flying.mul_(active[0])
        en_route = flying.clone() if geo.obstacle_sensed is not None else None
        self.energy_j.addcmul_(self.power.power_from(horizontal_sq, vz), flying, value=self.dt)
        newly = flying.mul_(at_slot)
        self.first_arrival_sum.addcmul_(newly, time)
        self.arrived_f.add_(newly)
        self.path_m.addcmul_(speed, live_f, value=self.dt)
        torch.maximum(self.left_airspace_f, outside * live_f, out=self.left_airspace_f)
        error = geo.slot_dist.mean(0) if active is None else geo.slot_dist.sum(0) * active[1]
        torch.where(live, error, self.formation_error, out=self.formation_error)
        self.episode_reward.addcmul_(team_reward, live_f)
        self.steps += live
        if geo.obstacle_sensed is not None:
            self._encounters(en_route, step_f, velocity, speed, geo.obstacle_sensed)

    def _encounters(self, en_route: torch.Tensor, step_f: torch.Tensor, velocity: torch.Tensor, speed: torch.Tensor,
                    sensed: torch.Tensor) -> None:
        # ``en_route`` (N, B): running and not arrived before this step. Only a drone still on its
        # way can answer: the stop at its slot is arrival, not a response, so an encounter a drone
        # flies through without turning stays unanswered.
        # pending encounters answered by this step's velocity
        ref = self.ref_velocity
        dot = ref[0] * velocity[0]
        dot.addcmul_(ref[1], velocity[1]).addcmul_(ref[2], velocity[2])
        turned = torch.lt(dot, (self.ref_speed * speed).mul_(self.cos_response), out=dot)
        ref_stopped = torch.le(self.ref_speed, STOP_SPEED, out=self._pair_flag)
        stopped = torch.le(speed, STOP_SPEED, out=self._flag)
        start_stop = torch.ne(ref_stopped, stopped, out=ref_stopped)
        answered = torch.maximum(turned, start_stop, out=turned).mul_(self.pending_f).mul_(en_route)
        waited = (step_f - self.encounter_step).mul_(answered)
        self.response_sum_s.add_(waited.sum(0), alpha=self.dt)
        self.answered += answered.sum(0)
        self.pending_f.sub_(answered)
        # obstacles entering the sensing range of drones still on their way: sensed ∧ ¬sensed_prev ∧ ¬pending
        # as 0/1 floats is (sensed − sensed_prev − pending)⁺; x·(1 − new) + y·new selects exactly
        go = torch.rsub(self.arrived_f, 1.0).mul_(en_route)  # and not arriving with this step either
        new = (sensed - self.sensed_prev).sub_(self.pending_f).clamp_min_(0.0).mul_(go)
        keep = torch.rsub(new, 1.0)
        self.encounter_step.mul_(keep).addcmul_(new, step_f)
        ref.mul_(keep).addcmul_(new, velocity[:, None])
        self.ref_speed.mul_(keep).addcmul_(new, speed)
        self.pending_f.add_(new)
        self.sensed_prev.copy_(sensed)

    def collided(self) -> torch.Tensor:
        """(N, B) bool: drones with at least one collision this episode."""
        return torch.maximum(self.hit_drone_f, self.hit_obstacle_f) > 0.5

    def finished(
        self, ids: torch.Tensor, seeds: torch.Tensor, has_obstacles: bool, active: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Per-episode values of environments ``ids`` (k,): each key of :data:`RECORD_KEYS` → (k,) tensor
        (float64; ``steps`` and ``seed`` int64). ``active`` (N, k) bool: the real drones of a padded world;
        every mean over drones is then over them alone."""
        f64 = torch.float64
        hit_d, hit_o = self.hit_drone_f[:, ids] > 0.5, self.hit_obstacle_f[:, ids] > 0.5
        if active is not None:  # parked drones never collide; the mask only makes that explicit
            hit_d, hit_o = hit_d & active, hit_o & active
        hit = hit_d | hit_o
        arrived = self.arrived_f[:, ids] > 0.5
        completed = arrived & ~hit
        if active is None:
            success = completed.all(0)
            first = torch.where(arrived, self.first_arrival_sum[:, ids], math.nan).to(f64)
            last = first.amax(0)

            def mean(x: torch.Tensor) -> torch.Tensor:
                return x.to(f64).mean(0)
        else:
            count = active.sum(0).to(f64)
            success = (completed | ~active).all(0)
            first = torch.where(arrived, self.first_arrival_sum[:, ids], math.nan).to(f64)
            last = torch.where(active, first, -math.inf).amax(0)

            def mean(x: torch.Tensor) -> torch.Tensor:
                return (x.to(f64) * active).sum(0) / count
        n_arrived = arrived.sum(0)
        arrival_mean = torch.where(arrived, first, 0.0).sum(0) / n_arrived
        energy_kj = self.energy_j[:, ids].to(f64) / 1000.0
        answered = self.answered[:, ids].to(f64).sum(0)
        nan = torch.full((len(ids),), math.nan, dtype=f64, device=ids.device)
        min_sep = self.min_separation[ids].to(f64)
        min_clear = self.min_clearance[ids].to(f64)
        return {
            "collision_rate": mean(hit),
            "drone_collision_rate": mean(hit_d),
            "obstacle_collision_rate": mean(hit_o),
            "episode_collision": hit.any(0).to(f64),
            "completion_rate": mean(completed),
            "mission_success": success.to(f64),
            "timeout_rate": mean(~hit & ~arrived),
            "flight_time_s": torch.where(success, last, nan),
            "arrival_time_s": torch.where(n_arrived > 0, arrival_mean, nan),
            "energy_kj": mean(energy_kj),
            "swarm_energy_kj": energy_kj.sum(0),
            "response_time_s": torch.where(answered > 0, self.response_sum_s[:, ids].to(f64).sum(0) / answered, nan),
            "unanswered_encounters": self.pending_f[..., ids].to(f64).sum((0, 1)),
            "formation_error_m": self.formation_error[ids].to(f64),
            "min_separation_m": torch.where(torch.isinf(min_sep), nan, min_sep),
            "min_clearance_m": torch.where(torch.isinf(min_clear), nan, min_clear) if has_obstacles else nan,
            "path_length_m": mean(self.path_m[:, ids]),
            "boundary_violation_rate": mean(self.left_airspace_f[:, ids]),
            "episode_reward": self.episode_reward[ids].to(f64),
            "steps": self.steps[ids].clone(),
            "seed": seeds[ids].clone(),
        }
