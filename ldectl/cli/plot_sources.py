"""Where the figures of ``ldectl plot`` get their data: runs' training logs and one flown episode.

``ldectl.report`` only draws; this module gathers what it draws.
``plot curves`` reads each run's training records (``metrics.jsonl``, or
``metrics.h5``), honouring resume markers, and groups the runs that differ
only by seed (:func:`training_curve_lines`). ``plot trajectory``
flies one episode of a controller or a run, records it to a trajectory file
and reads it back as a :class:`~ldectl.report.trajectory.Trajectory`
(:func:`fly_episode`, :func:`read_trajectory`), then draws it
(:func:`fly_and_plot`).

The evaluation and the trajectory file's reader pull in torch and h5py, so
they are imported where they are used: ``plot curves`` loads without them.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ldectl.errors import CheckpointError, UsageError
from ldectl.evaluation.compare.seed_groups import group_by_seed
from ldectl.report import require_matplotlib
from ldectl.report.curves import RunCurves, curves_from_records
from ldectl.report.style import algo_label
from ldectl.report.trajectory import GIF_MAX_FRAMES, VIEWS, Trajectory, animate_trajectory, plot_trajectory
from ldectl.store.metrics_log import training_records
from ldectl.store.registry import Registry

# ----------------------------------------------------------------------------
# training curves


def training_curve_lines(registry: Registry, refs: Sequence[str]) -> list[list[RunCurves]]:
    """The runs ``refs`` name, as the lines of ``plot_training_curves``: one per run or seed group.

    A reference is a run id or label (its records come from ``metrics.jsonl``,
    or ``metrics.h5`` where the log is absent), or the path of a
    ``metrics.h5`` file, drawn on its own. Repeated references count once; a
    seed group is drawn where its first member is named.
    """
    if not refs:
        raise UsageError("no runs to plot", "RUN...", "pass run ids or labels (`ldectl runs list`)")
    runs, files, order, seen = [], {}, [], set()
    for ref in refs:
        path = Path(ref)
        if path.suffix == ".h5" and path.is_file():
            key = str(path.resolve())
            if key not in seen:
                from ldectl.store.metrics_h5 import read_records  # h5py only for metrics files

                files[key] = curves_from_records(read_records(path), path.parent.name or path.name, "run")
                order.append(key)
        else:
            run = registry.get(ref)
            key = run.id
            if key not in seen:
                runs.append(run)
                order.append(key)
        seen.add(key)
    curves = dict(files)
    for run in runs:
        manifest = run.manifest
        label = manifest.get("name") or f"{algo_label(str(manifest.get('algo')))} seed {manifest.get('seed')}"
        curves[run.id] = curves_from_records(training_records(run), str(label), str(manifest.get("algo") or "run"))
    grouped = {run.id: [m.id for m in members] for members in group_by_seed(runs) for run in members}
    lines, drawn = [], set()
    for key in order:
        if key in drawn:
            continue
        members = grouped.get(key, [key])
        drawn.update(members)
        lines.append([curves[m] for m in members])
    return lines


# ----------------------------------------------------------------------------
# one flown episode


@dataclass
class FlownEpisode:
    """One episode flown for a figure, with the labels its title and ``--json`` carry."""

    trajectory: Trajectory
    policy: str
    """The evaluation's policy label (a run's label or algorithm, or the controller name)."""
    algo: str
    """What the title names: the run's algorithm, else ``policy``."""
    scenario: str
    formation: str
    seed: int


def read_trajectory(path: Path | str, episode: int = 0) -> Trajectory:
    """Episode ``episode`` of a file written by ``evaluate(..., save_trajectories=path)``.

    The file's per-step datasets are ``(T, B, ...)``; frames after an episode's
    end repeat its last state and are cut off here (``steps[b] + 1`` frames).
    """
    from ldectl.evaluation.trajectories import read_trajectories

    path = Path(path)
    try:
        attrs, arrays = read_trajectories(path)
    except (OSError, ValueError) as exc:
        fix = "write it with `ldectl eval --save-trajectories`"
        raise CheckpointError(f"cannot read trajectory file: {exc}", str(path), fix) from None
    try:
        positions = arrays["positions"]
        count = positions.shape[1]
        if not 0 <= episode < count:
            raise UsageError(f"episode {episode} is not in the file ({count} episodes)", str(path), f"pick 0-{count - 1}")
        steps = int(arrays["steps"][episode]) + 1 if "steps" in arrays else positions.shape[0]
        obstacles = arrays.get("obstacle_positions", np.zeros((positions.shape[0], count, 0, 3)))
        m = obstacles.shape[2]
        return Trajectory(
            positions=np.asarray(positions[:steps, episode], dtype=float),
            obstacle_positions=np.asarray(obstacles[:steps, episode], dtype=float),
            obstacle_radius=np.asarray(arrays.get("obstacle_radius", np.zeros((count, m)))[episode], dtype=float),
            obstacle_mask=np.asarray(arrays.get("obstacle_mask", np.ones((count, m), dtype=bool))[episode], dtype=bool),
            slot_targets=np.asarray(arrays["slot_targets"][episode], dtype=float),
            collided=np.asarray(arrays["collided"][:steps, episode], dtype=bool),
            arrived=np.asarray(arrays["arrived"][:steps, episode], dtype=bool),
            dt=float(attrs.get("dt", 0.1)),
        )
    except KeyError as exc:
        raise CheckpointError(f"trajectory file has no {exc} dataset", str(path), "write it with a current ldectl") from None


def fly_episode(
    ref: str,
    *,
    scenario: str | None = None,
    formation: str | None = None,
    seed: int = 0,
    device: str = "auto",
    registry: Registry | None = None,
) -> FlownEpisode:
    """Fly one episode (seed ``seed``) of ``ref`` (a controller or a run) and record its trajectory.

    The scenario and formation default to the run's own (the specs it was
    trained on), for a controller to the experiment defaults.
    """
    from ldectl.evaluation.policies import evaluate_named

    root = None if registry is None else registry.root
    with tempfile.TemporaryDirectory(prefix="ldectl-trajectory-") as tmp:
        path = Path(tmp) / "trajectory.h5"
        # no scenario/formation given: evaluate_named flies the run's own (its inline specs), or the defaults
        result = evaluate_named(ref, scenario=scenario, formation=formation, episodes=1, seed=seed, device=device,
                                save_trajectories=path, registry=root)
        trajectory = read_trajectory(path)
    manifest = registry.get(result.run_id).manifest if registry is not None and result.run_id else {}
    return FlownEpisode(trajectory, policy=result.policy, algo=str(manifest.get("algo") or result.policy),
                        scenario=result.scenario, formation=result.formation, seed=seed)


def fly_and_plot(
    ref: str,
    out: Path | str,
    *,
    scenario: str | None = None,
    formation: str | None = None,
    seed: int = 0,
    view: str = "3d",
    gif: bool = False,
    frames: int = GIF_MAX_FRAMES,
    device: str = "auto",
    registry: Registry | None = None,
) -> dict[str, Any]:
    """Fly one episode of ``ref`` (:func:`fly_episode`) and draw it.

    Writes the still figure to ``out`` and, with ``gif``, the animation next
    to it (same name, ``.gif``). Returns what was written.
    """
    if view not in VIEWS:
        raise UsageError(f"view {view!r} is not one of {', '.join(VIEWS)}", "--view", "use top, side or 3d")
    if frames < 2:
        raise UsageError(f"--frames {frames} is too few for an animation", "--frames", "pass 2 or more")
    require_matplotlib()
    flown = fly_episode(ref, scenario=scenario, formation=formation, seed=seed, device=device, registry=registry)
    traj = flown.trajectory
    labels = {"policy": flown.algo, "scenario": flown.scenario, "formation": flown.formation, "seed": seed}
    written = {"out": str(plot_trajectory(traj, out, view=view, **labels))}
    if gif:
        gif_path = Path(out).with_suffix(".gif")
        written["gif"] = str(animate_trajectory(traj, gif_path, view=view, max_frames=frames, **labels))
    return {**written, "policy": flown.policy, "scenario": flown.scenario, "formation": flown.formation, "seed": seed,
            "view": view, "steps": traj.steps - 1}
