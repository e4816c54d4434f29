"""Flight paths of one episode: a still figure (3-D, top or side view) and an animation.

After the paper's trajectory figure: each drone's path from its spawn point
(black dot) to its formation slot (star), obstacles as light-brown spheres
(circles in the 2-D views), a moving obstacle's centre path dashed, and the
first collision of a drone, if any, as a red cross. The side view is the
vertical plane through the start point and the goal, so the climb to the
formation and the obstacles in the way read at once.

:class:`Trajectory` holds one episode in plain numpy arrays, and this module
only draws it: it never touches the simulator or the file the episode was
recorded to (``ldectl plot trajectory`` flies and reads one in
``ldectl.cli.plot_sources``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ldectl.errors import UsageError
from ldectl.report import require_matplotlib
from ldectl.report.style import RC_PARAMS, algo_label

View = Literal["top", "side", "3d"]
VIEWS: tuple[str, ...] = ("top", "side", "3d")

OBSTACLE_COLOR = "#C8A27A"  # light brown, as in the paper's figure
COLLISION_COLOR = "#D62728"
GIF_MAX_FRAMES = 80
GIF_FPS = 10
GIF_DPI = 110


@dataclass
class Trajectory:
    """One episode. T steps (the spawn state first), N drones, M obstacle slots.

    - ``positions``: (T, N, 3) m
    - ``obstacle_positions``: (T, M, 3) m
    - ``obstacle_radius``: (M,) m
    - ``obstacle_mask``: (M,) bool, False for padding
    - ``slot_targets``: (N, 3) m
    - ``collided``: (T, N) bool, True from a drone's first collision on
    - ``arrived``: (T, N) bool
    - ``dt``: s per step
    """

    positions: np.ndarray
    obstacle_positions: np.ndarray
    obstacle_radius: np.ndarray
    obstacle_mask: np.ndarray
    slot_targets: np.ndarray
    collided: np.ndarray
    arrived: np.ndarray
    dt: float

    @property
    def steps(self) -> int:
        return int(self.positions.shape[0])

    @property
    def drones(self) -> int:
        return int(self.positions.shape[1])

    def obstacles(self) -> list[int]:
        return [k for k in range(self.obstacle_radius.shape[0]) if self.obstacle_mask[k]]

    def moves(self, k: int) -> bool:
        path = self.obstacle_positions[:, k]
        return bool(np.ptp(path, axis=0).max() > 1e-6)


# ----------------------------------------------------------------------------
# projections


def _side_axis(traj: Trajectory) -> np.ndarray:
    """Unit horizontal direction from the start (swarm centroid at t=0) to the slots' centroid."""
    start = traj.positions[0, :, :2].mean(axis=0)
    goal = traj.slot_targets[:, :2].mean(axis=0)
    direction = goal - start
    norm = float(np.linalg.norm(direction))
    return direction / norm if norm > 1e-9 else np.array([1.0, 0.0])


def _project(points: np.ndarray, view: str, axis: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 2) in the plane of ``view``."""
    if view == "top":
        return points[..., :2]
    along = points[..., 0] * axis[0] + points[..., 1] * axis[1]
    return np.stack([along, points[..., 2]], axis=-1)


def _labels(view: str) -> tuple[str, str]:
    return ("x (m)", "y (m)") if view == "top" else ("along start→goal (m)", "altitude z (m)")


def _drone_colors(n: int) -> list[Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab20" if n > 10 else "tab10"]
    return [cmap(i % cmap.N) for i in range(n)]


def _first_collisions(traj: Trajectory) -> list[tuple[int, int]]:
    """(drone, step) of each drone's first collision."""
    hits = []
    for i in range(traj.drones):
        steps = np.flatnonzero(traj.collided[:, i])
        if steps.size:
            hits.append((i, int(steps[0])))
    return hits


# ----------------------------------------------------------------------------
# still figure


def _sphere(ax: Any, centre: np.ndarray, radius: float, alpha: float) -> Any:
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    return ax.plot_surface(
        centre[0] + radius * np.cos(u) * np.sin(v),
        centre[1] + radius * np.sin(u) * np.sin(v),
        centre[2] + radius * np.cos(v),
        color=OBSTACLE_COLOR,
        alpha=alpha,
        linewidth=0,
        shade=True,
    )


def _draw_3d(ax: Any, traj: Trajectory, colors: list[Any]) -> None:
    for k in traj.obstacles():
        path = traj.obstacle_positions[:, k]
        if traj.moves(k):
            _sphere(ax, path[0], traj.obstacle_radius[k], 0.15)
            _sphere(ax, path[-1], traj.obstacle_radius[k], 0.35)
            ax.plot(path[:, 0], path[:, 1], path[:, 2], "--", color="#8B6B4A", linewidth=1.0)
        else:
            _sphere(ax, path[0], traj.obstacle_radius[k], 0.35)
    for i in range(traj.drones):
        p = traj.positions[:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colors[i], linewidth=1.1)
    start = traj.positions[0]
    ax.scatter(start[:, 0], start[:, 1], start[:, 2], color="black", s=8, depthshade=False, label="start")
    slots = traj.slot_targets
    ax.scatter(slots[:, 0], slots[:, 1], slots[:, 2], marker="*", s=70, color="gold", edgecolor="black",
               linewidth=0.5, depthshade=False, label="formation slot")
    hits = _first_collisions(traj)
    if hits:
        pts = np.array([traj.positions[s, i] for i, s in hits])
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], marker="x", s=40, color=COLLISION_COLOR, depthshade=False,
                   label="first collision")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    _equal_3d(ax, traj)
    ax.view_init(elev=22, azim=-60)


def _equal_3d(ax: Any, traj: Trajectory) -> None:
    points = [traj.positions.reshape(-1, 3), traj.slot_targets]
    for k in traj.obstacles():
        r = traj.obstacle_radius[k]
        points += [traj.obstacle_positions[:, k] - r, traj.obstacle_positions[:, k] + r]
    cloud = np.concatenate(points)
    lo, hi = cloud.min(axis=0), cloud.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-3))


def _draw_2d(ax: Any, traj: Trajectory, colors: list[Any], view: str, upto: int | None = None) -> dict[str, Any]:
    """Draw the projected scene; returns the artists an animation updates."""
    from matplotlib.patches import Circle

    axis = _side_axis(traj)
    end = traj.steps if upto is None else upto + 1
    artists: dict[str, Any] = {"paths": [], "circles": {}}
    for k in traj.obstacles():
        path = _project(traj.obstacle_positions[:, k], view, axis)
        r = traj.obstacle_radius[k]
        centre = path[0] if upto is None else path[min(upto, traj.steps - 1)]
        if traj.moves(k):
            ax.plot(path[:, 0], path[:, 1], "--", color="#8B6B4A", linewidth=0.9, zorder=1)
            if upto is None:
                ax.add_patch(Circle(path[-1], r, facecolor=OBSTACLE_COLOR, edgecolor="#8B6B4A", alpha=0.55, zorder=1))
                ax.add_patch(Circle(path[0], r, facecolor=OBSTACLE_COLOR, edgecolor="none", alpha=0.2, zorder=1))
                continue
        circle = Circle(centre, r, facecolor=OBSTACLE_COLOR, edgecolor="#8B6B4A", alpha=0.55, zorder=1)
        ax.add_patch(circle)
        artists["circles"][k] = circle
    for i in range(traj.drones):
        p = _project(traj.positions[:end, i], view, axis)
        (line,) = ax.plot(p[:, 0], p[:, 1], color=colors[i], linewidth=1.1, zorder=2)
        artists["paths"].append(line)
    start = _project(traj.positions[0], view, axis)
    ax.scatter(start[:, 0], start[:, 1], color="black", s=8, zorder=3, label="start")
    slots = _project(traj.slot_targets, view, axis)
    ax.scatter(slots[:, 0], slots[:, 1], marker="*", s=70, color="gold", edgecolor="black", linewidth=0.5, zorder=4,
               label="formation slot")
    if upto is not None:  # the animation marks where each drone is now
        now = _project(traj.positions[upto], view, axis)
        artists["heads"] = ax.scatter(now[:, 0], now[:, 1], color=colors, s=14, edgecolor="black", linewidth=0.3, zorder=5)
    hits = [(i, s) for i, s in _first_collisions(traj) if upto is None or s <= upto]
    if hits and upto is None:
        pts = _project(np.array([traj.positions[s, i] for i, s in hits]), view, axis)
        ax.scatter(pts[:, 0], pts[:, 1], marker="x", s=40, color=COLLISION_COLOR, zorder=6, label="first collision")
    xlabel, ylabel = _labels(view)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_aspect("equal", adjustable="datalim")
    return artists


def _title(traj: Trajectory, policy: str, scenario: str, formation: str, seed: int | None) -> str:
    arrived = int(traj.arrived[-1].sum()) if traj.arrived.size else 0
    collided = int(traj.collided[-1].sum()) if traj.collided.size else 0
    seed_text = "" if seed is None else f", episode seed {seed}"
    return (
        f"{algo_label(policy)} · {scenario} · {formation}{seed_text}\n"
        f"{traj.drones} drones, {traj.steps * traj.dt:.1f} s: {arrived} arrived, {collided} collided"
    )


def plot_trajectory(
    traj: Trajectory,
    out: Path | str,
    *,
    view: str = "3d",
    policy: str = "",
    scenario: str = "",
    formation: str = "",
    seed: int | None = None,
) -> Path:
    """Draw one episode's flight paths into ``out`` (PNG)."""
    if view not in VIEWS:
        raise UsageError(f"view {view!r} is not one of {', '.join(VIEWS)}", "--view", "use top, side or 3d")
    require_matplotlib()
    import matplotlib.pyplot as plt

    colors = _drone_colors(traj.drones)
    with plt.rc_context({**RC_PARAMS, "axes.grid": view != "3d"}):
        if view == "3d":
            fig = plt.figure(figsize=(6.4, 5.6))
            ax = fig.add_subplot(projection="3d")
            _draw_3d(ax, traj, colors)
        else:
            fig, ax = plt.subplots(figsize=(6.0, 5.4))
            _draw_2d(ax, traj, colors, view)
        ax.set_title(_title(traj, policy, scenario, formation, seed))
        _legend(ax, traj)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format="png")
        plt.close(fig)
    return out


def _legend(ax: Any, traj: Trajectory) -> None:
    """Legend of the scatter markers plus proxies for obstacles and moving-obstacle paths."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    radii = sorted({float(traj.obstacle_radius[k]) for k in traj.obstacles()})
    if radii:
        handles.append(Patch(facecolor=OBSTACLE_COLOR, edgecolor="#8B6B4A", alpha=0.6))
        labels.append("obstacle (r = " + ", ".join(f"{r:g}" for r in radii) + " m)")
    if any(traj.moves(k) for k in traj.obstacles()):
        handles.append(Line2D([], [], linestyle="--", color="#8B6B4A"))
        labels.append("obstacle centre path")
    ax.legend(handles, labels, loc="upper left", frameon=True, framealpha=0.85)


# ----------------------------------------------------------------------------
# animation


def animate_trajectory(
    traj: Trajectory,
    out: Path | str,
    *,
    view: str = "top",
    policy: str = "",
    scenario: str = "",
    formation: str = "",
    seed: int | None = None,
    max_frames: int = GIF_MAX_FRAMES,
    fps: int = GIF_FPS,
) -> Path:
    """Write an animated GIF of the episode (at most ``max_frames`` frames, evenly spaced in time).

    The 3-D view animates in the 3-D projection; moving obstacles are redrawn
    each frame, static ones once.
    """
    if view not in VIEWS:
        raise UsageError(f"view {view!r} is not one of {', '.join(VIEWS)}", "--view", "use top, side or 3d")
    require_matplotlib()
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    frames = np.unique(np.linspace(0, traj.steps - 1, min(max_frames, traj.steps)).round().astype(int))
    colors = _drone_colors(traj.drones)
    title = _title(traj, policy, scenario, formation, seed).split("\n")[0]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with plt.rc_context({**RC_PARAMS, "axes.grid": view != "3d", "savefig.bbox": "standard"}):
        if view == "3d":
            fig = plt.figure(figsize=(5.6, 5.0))
            ax = fig.add_subplot(projection="3d")
            update = _animate_3d(ax, traj, colors, title)
        else:
            fig, ax = plt.subplots(figsize=(5.6, 5.0))
            update = _animate_2d(ax, traj, colors, view, title)
        update(int(frames[0]))  # the layout is fitted to a drawn frame, title included
        fig.tight_layout()
        # Drive the writer directly: FuncAnimation would draw every frame two more times.
        writer = PillowWriter(fps=fps)
        with writer.saving(fig, str(out), dpi=GIF_DPI):
            for step in frames:
                update(int(step))
                writer.grab_frame()
        plt.close(fig)
    return out


def _animate_2d(ax: Any, traj: Trajectory, colors: list[Any], view: str, title: str) -> Any:
    artists = _draw_2d(ax, traj, colors, view, upto=0)
    axis = _side_axis(traj)
    # fix the limits to the whole episode, so the frame does not jump
    everything = _project(np.concatenate([traj.positions.reshape(-1, 3), traj.slot_targets]), view, axis)
    pad = max(float(traj.obstacle_radius.max(initial=0.0)), 2.0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(everything[:, 0].min() - pad, everything[:, 0].max() + pad)
    ax.set_ylim(everything[:, 1].min() - pad, everything[:, 1].max() + pad)
    _legend(ax, traj)

    def update(step: int) -> None:
        for i, line in enumerate(artists["paths"]):
            p = _project(traj.positions[: step + 1, i], view, axis)
            line.set_data(p[:, 0], p[:, 1])
        artists["heads"].set_offsets(_project(traj.positions[step], view, axis))
        for k, circle in artists["circles"].items():
            circle.center = tuple(_project(traj.obstacle_positions[step, k], view, axis))
        ax.set_title(f"{title}\nt = {step * traj.dt:.1f} s")

    return update


def _animate_3d(ax: Any, traj: Trajectory, colors: list[Any], title: str) -> Any:
    for k in traj.obstacles():
        if not traj.moves(k):
            _sphere(ax, traj.obstacle_positions[0, k], traj.obstacle_radius[k], 0.3)
    lines = [ax.plot([], [], [], color=colors[i], linewidth=1.1)[0] for i in range(traj.drones)]
    slots = traj.slot_targets
    ax.scatter(slots[:, 0], slots[:, 1], slots[:, 2], marker="*", s=60, color="gold", edgecolor="black", linewidth=0.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    _equal_3d(ax, traj)
    ax.view_init(elev=22, azim=-60)
    moving: list[Any] = []

    def update(step: int) -> None:
        for i, line in enumerate(lines):
            p = traj.positions[: step + 1, i]
            line.set_data(p[:, 0], p[:, 1])
            line.set_3d_properties(p[:, 2])
        while moving:
            moving.pop().remove()
        for k in traj.obstacles():
            if traj.moves(k):
                moving.append(_sphere(ax, traj.obstacle_positions[step, k], traj.obstacle_radius[k], 0.3))
        ax.set_title(f"{title}\nt = {step * traj.dt:.1f} s")

    return update

