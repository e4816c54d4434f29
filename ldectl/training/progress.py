"""What a training loop counts and reports: its counters, the score that picks ``best``, progress for a display.

:class:`Counters` is stored as JSON in every checkpoint; :class:`ProgressSnapshot`
is what a :class:`TrainObserver` (the CLI's progress bar) is shown;
:class:`MemberParts` is what a seed group's member borrows from its group.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = ["Counters", "MemberParts", "ProgressSnapshot", "TrainObserver", "eval_score"]


def eval_score(metrics: dict[str, dict[str, Any]]) -> float:
    """The score that picks ``best``: completion rate − collision rate (means over eval episodes)."""
    completion = metrics.get("completion_rate", {}).get("mean")
    collision = metrics.get("collision_rate", {}).get("mean")
    return float(completion or 0.0) - float(collision or 0.0)


@dataclass
class Counters:
    """Everything the loop counts; stored as JSON in each checkpoint (floats round-trip exactly)."""

    frames: int = 0
    env_steps: int = 0
    episodes: int = 0
    episodes_started: int = 0
    updates: int = 0
    update_credit: float = 0.0
    next_eval: int = 0
    next_checkpoint: int = 0
    next_log: int = 0
    best_score: float | None = None
    best_frame: int | None = None
    last_eval_frame: int | None = None
    last_checkpoint_frame: int | None = None
    loss_sums: dict[str, float] = field(default_factory=dict)
    loss_count: int = 0
    recent: list[list[float]] = field(default_factory=list)  # [swarm reward, completion, collision] of recent episodes
    last_eval: dict[str, float | None] | None = None
    best_eval: dict[str, float | None] | None = None
    wall_s: float = 0.0


@dataclass(frozen=True)
class ProgressSnapshot:
    """What a progress display shows; ``done``/``total`` count frames or episodes (``unit``)."""

    unit: str
    done: int
    total: int
    frames: int
    episodes: int
    swarm_reward: float | None
    completion: float | None
    collision: float | None
    best_score: float | None


class TrainObserver(Protocol):
    """Receives progress (the CLI's rich bar is one; tests pass none)."""

    def start(self, snapshot: ProgressSnapshot) -> None: ...

    def update(self, snapshot: ProgressSnapshot) -> None: ...

    def stop(self) -> None: ...


@dataclass(frozen=True)
class MemberParts:
    """What a member of a seed group borrows from its group instead of building (see :mod:`ldectl.training.group`):
    its slice of the group's world, its view of the stacked learner, and its slice of the world's tape."""

    world: Any
    algo: Any
    tape: Any
