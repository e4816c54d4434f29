"""Top and side views of a formation or a scenario (`formations show --plot`, `scenarios show --plot`).

Both figures have two panels drawn to scale in metres: the top view (x-y) and
the side view (x-z). A formation shows its slot offsets around the centre; a
scenario shows the airspace, each obstacle as a circle of its radius with the
path its motion sweeps, the spawn grid and the goal slots of the default
formation, and for a random scenario the corridor its obstacles are drawn in.
Needs matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from ldectl.errors import UsageError
from ldectl.report import require_matplotlib
from ldectl.report.style import RC_PARAMS

VIEWS = (("top view", 1, "y (m)"), ("side view", 2, "z (m)"))  # panel title, second axis index, its label
OBSTACLE_COLOR = "#D55E00"
SPAWN_COLOR = "#7F7F7F"
SLOT_COLOR = "#0072B2"
_PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def _pyplot() -> Any:
    try:
        require_matplotlib()
    except UsageError as exc:
        raise UsageError("--plot needs matplotlib", exc.where, exc.fix) from None
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, plt: Any, out: Path) -> Path:
    try:
        fig.savefig(out)
    except OSError as exc:
        why = exc.strerror or str(exc)
        raise UsageError(f"cannot write the plot {out}", why, "give a file in an existing, writable folder") from None
    finally:
        plt.close(fig)
    return out


def plot_formation(spec: BaseModel, out: Path, title: str) -> Path:
    """Slot offsets ``(N, 3)`` from the formation centre, numbered, in top and side view; writes ``out``."""
    plt = _pyplot()
    slots = spec.slot_offsets()
    reach = max(float(np.abs(slots).max()), spec.spacing) + spec.spacing
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.5))
        for ax, (view, axis, label) in zip(axes, VIEWS, strict=True):
            ax.scatter(slots[:, 0], slots[:, axis], color=SLOT_COLOR, zorder=3, label="slot")
            for k, slot in enumerate(slots if axis == 1 else []):  # numbers in the top view only: side-view slots overlap
                ax.annotate(str(k), (slot[0], slot[axis]), textcoords="offset points", xytext=(4, 4), fontsize=7)
            ax.plot([0.0], [0.0], marker="+", color="black", markersize=10, linestyle="none", label="formation centre")
            _frame(ax, view, label, (-reach, reach), (-reach, reach))
        axes[0].legend(loc="upper right")
        fig.suptitle(f"{title}: {spec.n_slots} slots, spacing {spec.spacing:g} m, closest {spec.min_slot_distance():.3g} m")
        return _save(fig, plt, out)


def plot_scenario(spec: BaseModel, out: Path, title: str, formation: BaseModel | None = None) -> Path:
    """Airspace, obstacles (true radius) and their motion paths, spawn grid and goal slots; writes ``out``.

    ``formation`` sets the swarm drawn at spawn and goal; by default the
    default experiment's formation.
    """
    plt = _pyplot()
    formation = formation if formation is not None else _default_formation()
    spawn = spec.spawn_points(formation.slot_offsets())
    slots = np.asarray(spec.goal) + formation.slot_offsets()
    low, high = np.asarray(spec.airspace.low), np.asarray(spec.airspace.high)
    with plt.rc_context(RC_PARAMS):
        fig, axes = plt.subplots(1, 2, figsize=(11.0, 5.5))
        for ax, (view, axis, label) in zip(axes, VIEWS, strict=True):
            ax.add_patch(plt.Rectangle((low[0], low[axis]), *(high - low)[[0, axis]], fill=False, linestyle=":", color="black"))
            for k, ob in enumerate(getattr(spec, "obstacles", [])):
                _draw_obstacle(ax, plt, k, ob, axis)
            if spec.kind == "random":
                _draw_corridor(ax, plt, spec, spawn.mean(axis=0), axis)
            swarm = f"{formation.name or formation.kind}, {formation.n_slots} drones"
            ax.scatter(spawn[:, 0], spawn[:, axis], s=10, color=SPAWN_COLOR, label=f"spawn ({swarm})", zorder=3)
            ax.scatter(slots[:, 0], slots[:, axis], s=10, color=SLOT_COLOR, label="goal slots", zorder=3)
            pad = 0.03 * float((high - low).max())
            _frame(ax, view, label, (low[0] - pad, high[0] + pad), (low[axis] - pad, high[axis] + pad))
        axes[0].legend(loc="upper left")
        fig.suptitle(f"{title}: {spec.description}" if spec.description else title, fontsize=9)
        return _save(fig, plt, out)


def _default_formation() -> BaseModel:
    from ldectl.specs.experiment import ExperimentSpec
    from ldectl.specs.loading import load_formation

    return load_formation(ExperimentSpec.model_fields["formation"].default)


def _frame(ax: Any, view: str, ylabel: str, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    ax.set_title(view)
    ax.set_xlabel("x (m)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")


def _draw_obstacle(ax: Any, plt: Any, k: int, ob: Any, axis: int) -> None:
    """The sphere at t = 0 as a circle, and the path its centre follows (dashed)."""
    p = _start_position(ob)
    motion = ob.motion
    ax.add_patch(plt.Circle((p[0], p[axis]), ob.radius, color=OBSTACLE_COLOR, alpha=0.35, label="obstacle" if k == 0 else None))
    ax.annotate(f"{k} {motion.kind}" if axis == 1 else str(k), (p[0], p[axis]), ha="center", va="center", fontsize=7)
    path = _motion_path(ob)
    if path is not None:
        ax.plot(path[:, 0], path[:, axis], linestyle="--", linewidth=0.9, color=OBSTACLE_COLOR)
    if motion.kind == "random_walk":  # the farthest it can get in 10 s
        reach = ob.radius + 10.0 * motion.speed
        ax.add_patch(plt.Circle((p[0], p[axis]), reach, fill=False, linestyle=":", color=OBSTACLE_COLOR))


def _start_position(ob: Any) -> np.ndarray:
    """Where the obstacle is at t = 0 (``position`` is a circle's centre, a harmonic's rest point)."""
    p = np.asarray(ob.position, dtype=float)
    motion = ob.motion
    if motion.kind == "harmonic":
        axis = np.asarray(motion.axis, dtype=float)
        return p + motion.amplitude * math.sin(motion.phase) * axis / np.linalg.norm(axis)
    if motion.kind == "circular":
        u, v = _PLANE_AXES[motion.plane]
        p = p.copy()
        p[u] += motion.radius * math.cos(motion.phase)
        p[v] += motion.radius * math.sin(motion.phase)
    return p


def _motion_path(ob: Any) -> np.ndarray | None:
    """Points ``(K, 3)`` along the obstacle centre's path (one period, or 10 s of linear motion)."""
    p = np.asarray(ob.position, dtype=float)
    motion = ob.motion
    if motion.kind == "harmonic":
        axis = np.asarray(motion.axis, dtype=float)
        axis /= np.linalg.norm(axis)
        return np.stack([p - motion.amplitude * axis, p + motion.amplitude * axis])
    if motion.kind == "circular":
        u, v = _PLANE_AXES[motion.plane]
        angle = np.linspace(0.0, 2.0 * math.pi, 73)
        path = np.repeat(p[None, :], len(angle), axis=0)
        path[:, u] += motion.radius * np.cos(angle)
        path[:, v] += motion.radius * np.sin(angle)
        return path
    if motion.kind == "linear":
        return np.stack([p, p + 10.0 * np.asarray(motion.velocity, dtype=float)])
    return None


def _draw_corridor(ax: Any, plt: Any, spec: BaseModel, start: np.ndarray, axis: int) -> None:
    """The spawn-goal segment, and the band (± lateral_max) along the stretch of it where random obstacles go."""
    gen = spec.generator
    goal = np.asarray(spec.goal, dtype=float)
    ax.plot([start[0], goal[0]], [start[axis], goal[axis]], linestyle=":", color=OBSTACLE_COLOR, linewidth=0.9)
    a, b = ((start + f * (goal - start))[[0, axis]] for f in (gen.corridor_start, gen.corridor_end))
    direction = b - a
    length = float(np.linalg.norm(direction))
    normal = np.array([-direction[1], direction[0]]) / length if length > 0 else np.array([0.0, 1.0])
    offset = gen.lateral_max * normal
    band = np.array([a + offset, b + offset, b - offset, a - offset])
    ax.add_patch(plt.Polygon(band, closed=True, color=OBSTACLE_COLOR, alpha=0.2, label="obstacle corridor"))
