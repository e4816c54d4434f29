"""Replay buffer: preallocated tensors on the training device holding joint transitions.

One transition is one environment's joint step: every drone's observation,
action and reward, the team reward, the next observation and whether the
episode *terminated* (a time-limit truncation is not stored as an end: the
update bootstraps through it). ``add`` takes a whole batch of B environments
at once and writes it into a ring; ``sample`` draws uniformly with an
explicit generator.

Memory. A transition holds two observations, so it costs about
``2·N·(12 + 6K + 7M)`` floats: 6.7 kB for N = 9, K = 8, M = 4 in float32,
and the paper's 10⁶ transitions would take 6.7 GB. The buffer therefore
allocates ``min(capacity, max_bytes // bytes_per_transition)`` slots
(``max_bytes`` default 4 GiB, ours) and reports both numbers; pass a larger
``max_bytes`` on a machine that has the memory, or ``obs_dtype=torch.float16``
to halve the observation storage (samples come back as float32).

Other learners store other rows: ``action_shape``/``action_dtype`` change the
action column (the discrete learners keep one int64 index per drone), and
``extra_fields`` adds named columns (a global state, the previous actions)
that ``add`` then requires and :meth:`ReplayBuffer.rows` returns; the
segments on disk carry every column.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields

import torch

from ldectl.algos.learner import Batch
from ldectl.sim.types import NEIGHBOUR_DIM, OBSTACLE_DIM, SELF_DIM, Observation

DEFAULT_MAX_BYTES = 4 * 2**30
AGENT_MASK = "agent_mask"
"""The extra column (N,) bool a padded world's transitions carry: which drones are real (docs/swarm-sizes.md)."""
_OBS_FIELDS = tuple(f.name for f in fields(Observation))


class ReplayBuffer:
    """A ring of joint transitions for a swarm of ``num_agents`` drones, stored on ``device``."""

    def __init__(
        self,
        capacity: int,
        *,
        num_agents: int,
        action_dims: int,
        max_neighbours: int,
        max_obstacles: int,
        device: torch.device | str = "cpu",
        max_bytes: int = DEFAULT_MAX_BYTES,
        obs_dtype: torch.dtype = torch.float32,
        action_shape: tuple[int, ...] | None = None,
        action_dtype: torch.dtype = torch.float32,
        extra_fields: Mapping[str, tuple[tuple[int, ...], torch.dtype]] | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity {capacity} must be at least 1")
        n, k, m = num_agents, max_neighbours, max_obstacles
        obs_shapes = {
            "self_features": ((n, SELF_DIM), obs_dtype),
            "neighbours": ((n, k, NEIGHBOUR_DIM), obs_dtype),
            "neighbour_mask": ((n, k), torch.bool),
            "obstacles": ((n, m, OBSTACLE_DIM), obs_dtype),
            "obstacle_mask": ((n, m), torch.bool),
        }
        shapes = {f"obs/{name}": spec for name, spec in obs_shapes.items()}
        shapes |= {f"next_obs/{name}": spec for name, spec in obs_shapes.items()}
        shapes |= {
            "actions": ((n, *(action_shape if action_shape is not None else (action_dims,))), action_dtype),
            "rewards": ((n,), torch.float32),
            "team_reward": ((), torch.float32),
            "terminated": ((), torch.bool),
        }
        self.extra_keys = tuple(extra_fields or {})
        clash = set(self.extra_keys) & set(shapes)
        if clash:
            raise ValueError(f"extra replay fields {sorted(clash)} clash with the standard ones")
        shapes |= dict(extra_fields or {})
        self.bytes_per_transition = sum(
            torch.Size(shape).numel() * torch.empty((), dtype=dtype).element_size() for shape, dtype in shapes.values()
        )
        self.requested_capacity = capacity
        self.capacity = max(1, min(capacity, max_bytes // self.bytes_per_transition))
        self.device = torch.device(device)
        self._data = {
            key: torch.zeros((self.capacity, *shape), dtype=dtype, device=self.device) for key, (shape, dtype) in shapes.items()
        }
        self.position = 0  # next slot to write
        self.size = 0  # filled slots

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes allocated for storage."""
        return self.capacity * self.bytes_per_transition

    def add(
        self,
        obs: Observation,
        actions: torch.Tensor,
        reward: torch.Tensor,
        team_reward: torch.Tensor,
        next_obs: Observation,
        terminated: torch.Tensor,
        extra: Mapping[str, torch.Tensor] | None = None,
    ) -> None:
        """Store B transitions at once.

        Observations (B, N, …), actions (B, N, A), reward (B, N), team_reward (B,), terminated (B,) bool,
        and every one of the ``extra_fields`` (B, …) in ``extra``.

        A batch larger than the capacity keeps only its last ``capacity`` rows.
        """
        rows = {f"obs/{name}": t for name, t in obs.tensors().items()}
        rows |= {f"next_obs/{name}": t for name, t in next_obs.tensors().items()}
        rows |= {"actions": actions, "rewards": reward, "team_reward": team_reward, "terminated": terminated}
        given = dict(extra or {})
        if set(given) != set(self.extra_keys):
            raise ValueError(f"replay add: extra fields {sorted(given)} given, {sorted(self.extra_keys)} expected")
        rows |= given
        b = actions.shape[0]
        for key, value in rows.items():
            expected = (b, *self._data[key].shape[1:])
            if tuple(value.shape) != expected:
                raise ValueError(f"replay add: {key} has shape {tuple(value.shape)}, expected {expected}")
        if b > self.capacity:
            rows = {key: value[b - self.capacity :] for key, value in rows.items()}
            b = self.capacity
        # Two contiguous slices: up to the end of the ring, then from its start.
        head = min(b, self.capacity - self.position)
        for key, value in rows.items():
            store = self._data[key]
            value = value.to(device=self.device, dtype=store.dtype)
            store[self.position : self.position + head] = value[:head]
            store[: b - head] = value[head:]
        self.position = (self.position + b) % self.capacity
        self.size = min(self.size + b, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement.

        The indices are drawn on the generator's device (the trainer keeps its
        generators on the CPU so their state can be checkpointed) and moved here.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer; add transitions first")
        index = torch.randint(0, self.size, (batch_size,), generator=generator, device=generator.device).to(self.device)
        picked = self.rows(index)

        def observation(prefix: str) -> Observation:
            return Observation(**{name: _as_float32(picked[f"{prefix}/{name}"]) for name in _OBS_FIELDS})

        return Batch(
            obs=observation("obs"),
            actions=picked["actions"],
            rewards=picked["rewards"],
            team_reward=picked["team_reward"],
            next_obs=observation("next_obs"),
            terminated=picked["terminated"],
            agent_mask=picked.get(AGENT_MASK),
        )

    def rows(self, slots: torch.Tensor) -> dict[str, torch.Tensor]:
        """Every column at ring ``slots`` (…) int64, by key (``obs/…``, ``next_obs/…``, ``actions``, …, the extras)."""
        slots = slots.to(self.device)
        return {key: store[slots] for key, store in self._data.items()}

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The filled part of the ring and its cursor, for exact resume.

        ``data/<key>`` are views of the storage (no copy of what may be
        gigabytes): write them out before the next ``add``.
        """
        state = {f"data/{key}": store[: self.size] for key, store in self._data.items()}
        state["position"] = torch.tensor(self.position, dtype=torch.int64)
        state["size"] = torch.tensor(self.size, dtype=torch.int64)
        state["capacity"] = torch.tensor(self.capacity, dtype=torch.int64)
        return state

    def load_state_tensors(self, state: dict[str, torch.Tensor]) -> None:
        """Restore what :meth:`state_tensors` returned; the capacity must match."""
        capacity = int(state["capacity"])
        if capacity != self.capacity:
            raise ValueError(
                f"the saved replay buffer holds {capacity} transitions and this one {self.capacity}; "
                "resume with the same buffer_size and max_bytes"
            )
        expected = {f"data/{key}" for key in self._data} | {"position", "size", "capacity"}
        if set(state) != expected:
            missing, unknown = sorted(expected - set(state)), sorted(set(state) - expected)
            raise ValueError(f"replay state keys differ: missing {missing}, unknown {unknown}")
        size = int(state["size"])
        for key, store in self._data.items():
            saved = state[f"data/{key}"]
            if tuple(saved.shape) != (size, *store.shape[1:]):
                raise ValueError(f"replay state: data/{key} has shape {tuple(saved.shape)}, expected {(size, *store.shape[1:])}")
            store[:size] = saved.to(device=self.device, dtype=store.dtype)
            store[size:] = 0
        self.position = int(state["position"])
        self.size = size


def _as_float32(t: torch.Tensor) -> torch.Tensor:
    return t.float() if t.is_floating_point() and t.dtype != torch.float32 else t
