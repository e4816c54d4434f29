"""The batched world: B environments of N drones, stepped together on one device.

:class:`World` owns the state tensors (leading dimension B) and the step:
limit the commanded velocities, integrate the drones (the paper's v ← a,
p ← p + dt·v, or the options of :mod:`ldectl.sim.dynamics`: second-order
dynamics, command latency), move the obstacles, measure the new state once,
and derive the observation (imperfect under :mod:`ldectl.sim.sensing`),
the reward terms, the episode ends and the metric accumulators from that one
measurement. There is no Python loop over drones, obstacles or environments
in the step; resets run on the CPU (spawn jitter, slot assignment, random
layouts) and copy their results in.

Time: after k steps an environment is at t = k·dt. Episodes end after
``episode.max_steps`` steps (truncated) or once every drone has been within ε
of its slot for ``episode.hold_steps`` consecutive states (``end_when_held``;
at least one). The world never resets itself: after a step, read
:meth:`World.finished_metrics` for the ``done`` envs and call
:meth:`World.reset_at`. A finished environment can still be stepped (it keeps
integrating; its metrics are frozen and it reports no second ``done``).

Mixed worlds (docs/swarm-sizes.md). Given several ``formations`` or
``scenarios``, each environment flies the member its reset names
(``choices``). The drone dimension is the largest formation's N; an
environment of a smaller formation has padded drones, parked far outside the
airspace and far apart (never anyone's neighbour, never in collision, never
sensing an obstacle), on their own "slot" so the hold rule ignores them. Their
commands are ignored, and every reduction over drones (the global term, the
team reward, the metrics) counts the real drones only (:attr:`World.active`).
Scenarios of a mix share everything but their obstacles; obstacles are padded
to the largest count with the obstacle mask. A world of one formation and one
scenario never takes these paths: its numbers are those of a plain world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ldectl.sim.dynamics import CommandDelay, DoubleIntegrator
from ldectl.sim.energy import PowerModel
from ldectl.sim.hashing import check_seeds
from ldectl.sim.metrics import EpisodeRecorder
from ldectl.sim.motion import ObstacleField, ObstacleLayout
from ldectl.sim.observe import Geometry, Measurer, ObservationBuilder, SensingConfig, planes
from ldectl.sim.random_scenarios import random_obstacles
from ldectl.sim.reward import RewardConfig, global_shares, reward_terms
from ldectl.sim.sensing import ObservationDelay, SensingNoise
from ldectl.sim.spawn import assign_slots, spawn_positions
from ldectl.sim.speed_limit import limit_command
from ldectl.sim.types import Observation
from ldectl.sim.world_state import WorldAccessors
from ldectl.specs.checks import check_mixable, check_pair
from ldectl.specs.formation import FormationSpec
from ldectl.specs.obstacles import ObstacleSpec
from ldectl.specs.scenario import REWARD_TERMS, RandomScenarioSpec, ScenarioSpec

_MIN_LENGTH_SCALE = 1e-6  # m: below this the default L falls back to 1 m (a swarm spawned on its slots)
PARKING_CORNER = (-1000.0, -1000.0, -1000.0)  # m: padded drone j waits at this corner + j·PARKING_GAP along x
PARKING_GAP = 25.0  # m: above r_sense and d_safe, so parked drones never sense or touch one another (ours)


@dataclass
class StepResult:
    """What one step returns. B environments, N drones.

    - ``obs``: the observation of the new state
    - ``reward`` (B, N): per-drone reward (sum of ``terms``); ``team_reward`` (B,): its mean over drones
    - ``done`` (B,) bool: the episode ended with this step; ``truncated`` (B,) bool: ended by T_max
    - ``terms``: each reward term of docs/task.md#reward, weighted, (B, N); zeros when disabled
    - ``credit_reward`` (B, N): ``reward`` with the shared global term replaced by the drone's own share of
      it, w_g·‖p_i − slot_i‖/L without the 1/N mean; over the drones it sums to the same total (the
      per-drone credit a local critic can learn from, ours)
    """

    obs: Observation
    reward: torch.Tensor
    team_reward: torch.Tensor
    done: torch.Tensor
    truncated: torch.Tensor
    terms: dict[str, torch.Tensor]
    credit_reward: torch.Tensor


class World(WorldAccessors):
    """B environments of one scenario and formation.

    ``scenario``: a fixed or random scenario spec (its ``metrics`` section says
    how the episode metrics are measured, a random one's ``generator`` how
    layouts are drawn); ``formation``: a formation spec (N = its slot count).
    ``formations`` / ``scenarios``: the members of a mixed world (see the module
    docstring); each reset then names every environment's (formation, scenario)
    member pair, and N is the largest member's slot count.
    """

    def __init__(
        self,
        scenario: ScenarioSpec,
        formation: FormationSpec,
        num_envs: int,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        formations: Sequence[FormationSpec] | None = None,
        scenarios: Sequence[ScenarioSpec] | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs {num_envs} must be at least 1")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype {dtype} is not a floating-point type")
        self.formations = list(formations) if formations else [formation]
        self.scenarios = list(scenarios) if scenarios else [scenario]
        self._mixed = len(self.formations) > 1 or len(self.scenarios) > 1
        for k, member in enumerate(self.scenarios):
            check_mixable(scenario, member, f"scenarios.members.{k}")
        for sc_member in self.scenarios:
            for f_member in self.formations:
                check_pair(sc_member, f_member)
        self.scenario, self.formation = scenario, formation
        self._device = torch.device(device)
        self._dtype = dtype
        f = dict(device=self._device, dtype=dtype)
        b = num_envs
        n = max(member.n_slots for member in self.formations) if self._mixed else formation.n_slots
        self._padded = self._mixed and any(member.n_slots < n for member in self.formations)
        self._b, self._n = b, n
        drone, obs_spec, episode = scenario.drone, scenario.observation, scenario.episode
        self._planar = drone.action_dims == 2
        self._action_dims = drone.action_dims
        self._dt = episode.dt
        self._max_steps = episode.max_steps
        self._hold_needed = max(episode.hold_steps, 1)
        self._end_when_held = episode.end_when_held
        self._v_max, self._v_min, self._action_space = drone.v_max, drone.v_min, drone.action_space
        self._nominal_slots = np.asarray(scenario.goal, dtype=np.float64) + formation.slot_offsets()
        self._spawn_points = scenario.spawn_points(formation.slot_offsets())
        if self._mixed:
            goal = np.asarray(scenario.goal, dtype=np.float64)
            self._member_slots = [goal + member.slot_offsets() for member in self.formations]
            self._member_spawn = [scenario.spawn_points(member.slot_offsets()) for member in self.formations]
            self._parking = np.asarray(PARKING_CORNER) + np.outer(np.arange(n), [PARKING_GAP, 0.0, 0.0])
        # beyond the paper's first-order model (each None when the scenario does not ask for it)
        self._integrator = DoubleIntegrator(drone, self._dt) if drone.dynamics == "double_integrator" else None
        self._command_delay = None
        if drone.command_latency_steps > 0:
            self._command_delay = CommandDelay(drone.command_latency_steps, b, n, drone.action_dims, **f)

        # obstacles
        if self._mixed:
            m, kinds = 0, set()
            for member in self.scenarios:
                member_m, member_kinds = _obstacle_kinds(member)
                m, kinds = max(m, member_m), kinds | member_kinds
            self._fixed_layout: ObstacleLayout | None = None
        elif isinstance(scenario, RandomScenarioSpec):
            m = scenario.generator.count_max
            kinds = set(scenario.generator.motion_kinds) if m > 0 else set()
            self._fixed_layout = None
        else:
            m = len(scenario.obstacles)
            kinds = {ob.motion.kind for ob in scenario.obstacles}
            self._fixed_layout = ObstacleLayout.from_specs([scenario.obstacles], m)
        self._m = m
        low = torch.tensor(scenario.airspace.low, **f)
        high = torch.tensor(scenario.airspace.high, **f)
        self._low, self._high = low, high
        self._inv_extent = 2.0 / (high - low)
        self._goal = torch.tensor(scenario.goal, **f)
        self._obstacles_move = bool(kinds - {"static"})
        self._obstacles = ObstacleField(
            b, m, low, high, self._dt,
            has_walk="random_walk" in kinds, has_drift="linear" in kinds, has_periodic=bool(kinds & {"harmonic", "circular"}),
            device=self._device, dtype=dtype,
        )

        # configuration of the per-step parts
        self._sensing = SensingConfig(
            sense_radius=drone.sense_radius,
            max_neighbours=obs_spec.max_neighbours,
            max_obstacles=obs_spec.max_obstacles,
            position_scale=obs_spec.position_scale,
            velocity_scale=obs_spec.velocity_scale,
        )
        self._low_planes, self._high_planes = low.reshape(3, 1, 1), high.reshape(3, 1, 1)
        self._radius_offset = max(_largest_radius(member) for member in self.scenarios)
        self._measurer = Measurer(b, n, m, self._sensing, self._radius_offset, device=self._device, dtype=dtype)
        self._builder = ObservationBuilder(self._measurer, device=self._device, dtype=dtype)
        noise = SensingNoise(obs_spec, self._inv_extent)
        self._noise = noise if noise.active else None
        self._observation_delay = ObservationDelay(obs_spec.latency_steps) if obs_spec.latency_steps > 0 else None
        self._reward_cfg = RewardConfig.from_spec(scenario.reward, drone)
        self._length_scale = scenario.reward.length_scale
        self._arrival_radius = scenario.reward.arrival_radius

        # state
        self._state = torch.zeros(b, n, 6, **f)  # [position, velocity] rows: the observation's tables read them
        self._pos, self._vel = self._state[..., :3], self._state[..., 3:]
        self._slots = torch.zeros(b, n, 3, **f)
        self._slot_planes = torch.zeros(3, n, b, **f)
        self._slot_planes_bn = torch.zeros(3, b, n, **f)
        self._obstacle_radius_t = torch.zeros(m, b, **f)
        self._obstacle_pad_t = torch.zeros(m, b, **f)
        self._obstacle_planes = torch.zeros(3, m, b, **f)
        self._outside_low = torch.empty(3, n, b, **f)
        self._outside_high = torch.empty(3, n, b, **f)
        self._at_slot = torch.empty(n, b, **f)
        self._step = torch.zeros(b, dtype=torch.int64, device=self._device)
        self._time = torch.zeros(b, **f)
        self._hold = torch.zeros(b, dtype=torch.int64, device=self._device)
        self._finished = torch.zeros(b, dtype=torch.bool, device=self._device)
        self._inv_length = torch.ones(b, **f)
        self._seeds = torch.zeros(b, dtype=torch.int64, device=self._device)
        self._ready = torch.zeros(b, dtype=torch.bool)  # CPU: envs reset at least once
        # mixed worlds: each env's member pair (CPU), its real drones and 1 / their count
        self._choices = torch.zeros(b, 2, dtype=torch.int64)
        self._active = torch.ones(b, n, dtype=torch.bool, device=self._device)
        self._active_f = torch.ones(n, b, **f)  # (N, B) like the geometry
        self._inv_count = torch.full((b,), 1.0 / n, **f)
        self._all_ready = False
        self._metrics = EpisodeRecorder(
            b, n, m,
            dt=self._dt, collision_distance=drone.collision_distance, body_radius=drone.body_radius,
            power=PowerModel.from_spec(scenario.energy), response_angle_deg=scenario.metrics.response_angle_deg,
            device=self._device, dtype=dtype,
        )

    # ------------------------------------------------------------------ reset
    def reset(self, seeds: Sequence[int] | torch.Tensor, choices: torch.Tensor | None = None) -> Observation:
        """Start a new episode in every environment; ``seeds`` (B,) episode seeds; ``choices`` (B, 2) int64: each
        env's (formation, scenario) member of a mixed world (default: the first of each)."""
        seeds_cpu = check_seeds(seeds, self._b)
        self._reset_ids(torch.arange(self._b), seeds_cpu, self._check_choices(choices, self._b))
        return self.observe()

    def reset_at(
        self, mask: torch.Tensor, seeds: Sequence[int] | torch.Tensor, choices: torch.Tensor | None = None
    ) -> None:
        """Start new episodes in the environments where ``mask`` (B,) is True; ``seeds`` (k,) in env order;
        ``choices`` (k, 2) their members in a mixed world."""
        mask_cpu = torch.as_tensor(mask).to("cpu", torch.bool).reshape(-1)
        if mask_cpu.numel() != self._b:
            raise ValueError(f"mask has {mask_cpu.numel()} entries for {self._b} environments")
        ids = mask_cpu.nonzero().reshape(-1)
        seeds_cpu = check_seeds(seeds, ids.numel())
        picked = self._check_choices(choices, ids.numel())
        if ids.numel():
            self._reset_ids(ids, seeds_cpu, picked)

    def _check_choices(self, choices: torch.Tensor | None, k: int) -> torch.Tensor:
        if choices is None:
            return torch.zeros(k, 2, dtype=torch.int64)
        out = torch.as_tensor(choices).to("cpu", torch.int64).reshape(-1, 2)
        if out.shape[0] != k:
            raise ValueError(f"choices have {out.shape[0]} rows for {k} environments")
        if k and (int(out[:, 0].min()) < 0 or int(out[:, 0].max()) >= len(self.formations)
                  or int(out[:, 1].min()) < 0 or int(out[:, 1].max()) >= len(self.scenarios)):
            raise ValueError(f"choices name members outside {len(self.formations)} formations and {len(self.scenarios)} scenarios")
        return out

    def _mixed_starts(
        self, seeds: torch.Tensor, choices: torch.Tensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[list[ObstacleSpec]]]:
        """Start points, slots (k, N, 3), length scales (k,), real-drone mask (k, N) and obstacle lists of the
        member pairs ``choices`` (k, 2) of a mixed world; padded drones start parked, on their own slot."""
        k, n, sc = seeds.numel(), self._n, self.scenario
        start = np.broadcast_to(self._parking, (k, n, 3)).copy()
        slots = start.copy()
        length = np.empty(k)
        active = np.zeros((k, n), dtype=bool)
        form = choices[:, 0].numpy()
        for f in np.unique(form):
            rows = np.nonzero(form == f)[0]
            nf = self.formations[f].n_slots
            st = spawn_positions(self._member_spawn[f], sc.spawn.jitter, seeds[torch.as_tensor(rows)])
            sl = assign_slots(st, self._member_slots[f], sc.slot_assignment, self._planar)
            if self._planar:
                st[..., 2] = sl[..., 2]
            if self._length_scale is not None:
                length[rows] = self._length_scale
            else:
                scale = np.linalg.norm(st - sl, axis=-1).mean(axis=1)
                length[rows] = np.where(scale < _MIN_LENGTH_SCALE, 1.0, scale)
            start[rows, :nf], slots[rows, :nf], active[rows, :nf] = st, sl, True
        drawn = []
        for seed, (f, s) in zip(seeds.tolist(), choices.tolist(), strict=True):
            member = self.scenarios[s]
            if isinstance(member, RandomScenarioSpec):
                drawn.append(random_obstacles(member, int(seed), self.formations[f].n_slots))
            else:
                drawn.append(list(member.obstacles))
        return start, slots, length, active, drawn

    def _reset_ids(self, ids_cpu: torch.Tensor, seeds: torch.Tensor, choices: torch.Tensor) -> None:
        if self._mixed:
            self._reset_mixed(ids_cpu, seeds, choices)
            return
        k, n, sc = ids_cpu.numel(), self._n, self.scenario
        start = spawn_positions(self._spawn_points, sc.spawn.jitter, seeds)
        slots = assign_slots(start, self._nominal_slots, sc.slot_assignment, self._planar)
        if self._planar:
            start[..., 2] = slots[..., 2]
        if self._length_scale is not None:
            length = np.full(k, self._length_scale)
        else:
            length = np.linalg.norm(start - slots, axis=-1).mean(axis=1)
            length = np.where(length < _MIN_LENGTH_SCALE, 1.0, length)
        if isinstance(sc, RandomScenarioSpec):
            drawn = [random_obstacles(sc, int(s), n) for s in seeds.tolist()]
            layout = ObstacleLayout.from_specs(drawn, self._m)
        else:
            fixed = self._fixed_layout
            layout = ObstacleLayout(**{name: np.repeat(getattr(fixed, name), k, axis=0) for name in fixed.__dataclass_fields__})
        self._load_episodes(ids_cpu, seeds, start, slots, length, layout)

    def _reset_mixed(self, ids_cpu: torch.Tensor, seeds: torch.Tensor, choices: torch.Tensor) -> None:
        start, slots, length, active, drawn = self._mixed_starts(seeds, choices)
        ids = ids_cpu.to(self._device)
        self._choices[ids_cpu] = choices
        self._active.index_copy_(0, ids, torch.as_tensor(active).to(self._device))
        self._active_f.copy_(self._active.T)
        self._inv_count.copy_(1.0 / self._active.sum(1).to(self._dtype))
        self._load_episodes(ids_cpu, seeds, start, slots, length, ObstacleLayout.from_specs(drawn, self._m))

    def _load_episodes(self, ids_cpu: torch.Tensor, seeds: torch.Tensor, start: np.ndarray, slots: np.ndarray,
                       length: np.ndarray, layout: ObstacleLayout) -> None:
        ids = ids_cpu.to(self._device)
        put = lambda dst, a: dst.index_copy_(0, ids, torch.as_tensor(a).to(device=self._device, dtype=dst.dtype))  # noqa: E731
        put(self._pos, start)
        put(self._slots, slots)
        put(self._inv_length, 1.0 / length)
        put(self._seeds, seeds)
        self._vel[ids] = 0.0
        self._step[ids] = 0
        self._time[ids] = 0.0
        self._hold[ids] = 0
        self._finished[ids] = False
        self._slot_planes.copy_(planes(self._slots))
        self._slot_planes_bn.copy_(self._slots.permute(2, 0, 1))
        self._obstacles.load(ids, layout, seeds)
        ob = self._obstacles
        self._obstacle_radius_t.copy_(ob.radius.T)
        self._obstacle_pad_t.copy_(ob.pad.T)
        self._obstacle_planes.copy_(planes(ob.position))
        self._builder.obstacles_changed()
        rel = ob.position[ids][:, None, :, :] - self._pos[ids][:, :, None, :]  # (k, N, M, 3)
        surface = torch.linalg.vector_norm(rel, dim=-1) - ob.radius[ids][:, None] + ob.pad[ids][:, None]
        self._metrics.reset(ids, (surface <= self._sensing.sense_radius).permute(2, 1, 0), self._obstacle_radius_t)
        self._ready[ids_cpu] = True
        self._all_ready = bool(self._ready.all())
        if self._command_delay is not None:
            self._command_delay.clear(ids)
        if self._observation_delay is not None:
            self._observation_delay.fill(ids, self._sensed(self._observe(self._measure())))

    # ------------------------------------------------------------------ step
    def step(self, actions: torch.Tensor) -> StepResult:
        """Advance every environment by dt; ``actions`` (B, N, action_dims) commanded velocities in m/s."""
        expected = (self._b, self._n, self._action_dims)
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions have shape {tuple(actions.shape)}; expected {expected} (B, N, action_dims)")
        if not self._all_ready:
            raise RuntimeError("step() before reset(): call reset(seeds) first")
        a = limit_command(actions.to(device=self._device, dtype=self._dtype), self._action_space, self._v_max, self._v_min)
        if self._padded:  # padded drones ignore their commands and stay parked
            a = a * self._active[..., None]
        if self._command_delay is not None:
            a = self._command_delay.push(a)
        step_velocity = self._vel  # the velocity the metrics see: displacement / dt
        if self._integrator is not None:
            step_velocity = self._integrator.advance(self._pos, self._vel, a)
        elif self._planar:
            self._vel[..., :2] = a
            self._pos.add_(self._vel, alpha=self._dt)
        else:
            self._vel.copy_(a)
            self._pos.add_(self._vel, alpha=self._dt)
        self._step += 1
        self._time.copy_(self._step).mul_(self._dt)
        if self._obstacles_move:
            self._obstacles.advance(self._step, self._time)
            self._obstacle_planes.copy_(self._obstacles.position.permute(2, 1, 0))
            self._builder.obstacles_changed()

        geo = self._measure()
        obs = self._sensed(self._observe(geo))
        if self._observation_delay is not None:
            obs = self._observation_delay.push(obs)
        q = geo.position
        # flags as 0/1 floats (see ldectl.sim.observe)
        below = torch.lt(q, self._low_planes, out=self._outside_low)
        above = torch.gt(q, self._high_planes, out=self._outside_high)
        outside = torch.maximum(below, above, out=below).amax(0)  # (N, B)
        if self._padded:
            outside = outside * self._active_f
        at_slot = torch.lt(geo.slot_dist, self._arrival_radius, out=self._at_slot)
        with_global = "global" in self._reward_cfg.enabled
        shares = global_shares(self._reward_cfg, geo, self._inv_length) if with_global else None
        inv_count = self._inv_count if self._padded else None
        terms_t = torch.stack(list(
            reward_terms(self._reward_cfg, geo, self._inv_length, outside, at_slot, shares, inv_count).values()
        ))
        if self._padded:  # padded drones earn nothing and count in no mean
            terms_t = terms_t * self._active_f
            if shares is not None:
                shares = shares * self._active_f
            reward_t = terms_t.sum(0)
            team = reward_t.sum(0) * self._inv_count
        else:
            reward_t = terms_t.sum(0)  # (N, B)
            team = reward_t.mean(0)
        # the credit reward: the shared global term swapped for the drone's own share of it
        credit_t = reward_t - terms_t[REWARD_TERMS.index("global")] + shares if shares is not None else reward_t

        self._hold.add_(1).mul_(at_slot.amin(0).to(torch.int64))
        time_up = self._step >= self._max_steps
        live = ~self._finished
        if self._end_when_held:
            held = self._hold >= self._hold_needed
            ended = (held | time_up) & live
            truncated = ended & ~held
        else:
            ended = time_up & live
            truncated = ended.clone()
        dtype = self._dtype
        self._metrics.update(
            live=live, live_f=live.to(dtype), step_f=self._step.to(dtype), time=self._time,
            velocity=planes(step_velocity), geo=geo, at_slot=at_slot, outside=outside, team_reward=team,
            active=(self._active_f, self._inv_count) if self._padded else None,
        )
        self._finished |= ended
        terms = dict(zip(REWARD_TERMS, terms_t.permute(0, 2, 1).contiguous().unbind(0), strict=True))  # each (B, N)
        return StepResult(
            obs=obs, reward=reward_t.T.contiguous(), team_reward=team, done=ended, truncated=truncated, terms=terms,
            credit_reward=credit_t.T.contiguous(),
        )

    def _measure(self) -> Geometry:
        return self._measurer(
            self._pos, self._slot_planes, self._obstacle_planes if self._m > 0 else None,
            self._obstacle_radius_t, self._obstacle_pad_t,
        )

    def _observe(self, geo: Geometry) -> Observation:
        ob = self._obstacles
        return self._builder(
            geo, self._state, self._slot_planes_bn, self._goal, self._low, self._inv_extent, ob.position, ob.velocity,
            ob.radius,
        )

    def _sensed(self, obs: Observation) -> Observation:
        """``obs`` as the drones sense it now: with the scenario's sensing noise (none by default)."""
        if self._noise is None:
            return obs
        return self._noise(obs, self._seeds, self._step)

    def observe(self) -> Observation:
        """The observation the drones have of the current state (of an earlier one under sensing latency)."""
        if self._observation_delay is not None:
            return self._observation_delay.current()
        return self._sensed(self._observe(self._measure()))

    # ------------------------------------------------------------------ metrics
    def finished_metrics(self, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-episode metrics (docs/metrics.md) of the environments where ``mask`` (B,) is True, in env order:
        each key of :data:`ldectl.sim.metrics.RECORD_KEYS` → (k,) tensor."""
        mask = torch.as_tensor(mask, device=self._device).to(torch.bool).reshape(-1)
        if mask.numel() != self._b:
            raise ValueError(f"mask has {mask.numel()} entries for {self._b} environments")
        ids = mask.nonzero().reshape(-1)
        active = self._active.T[:, ids] if self._padded else None
        return self._metrics.finished(ids, self._seeds, self._m > 0, active)


def _obstacle_kinds(scenario: ScenarioSpec) -> tuple[int, set[str]]:
    """Most obstacles of ``scenario`` and the motion kinds they use."""
    if isinstance(scenario, RandomScenarioSpec):
        m = scenario.generator.count_max
        return m, set(scenario.generator.motion_kinds) if m > 0 else set()
    return len(scenario.obstacles), {ob.motion.kind for ob in scenario.obstacles}


def _largest_radius(scenario: ScenarioSpec) -> float:
    if isinstance(scenario, RandomScenarioSpec):
        return scenario.generator.largest_radius
    return max((ob.radius for ob in scenario.obstacles), default=0.0)
