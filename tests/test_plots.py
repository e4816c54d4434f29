"""Tests for `ldectl plot curves|trajectory|bars` and `compare --plot`: each writes a real figure."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.report.style import ALGO_COLORS, colors_for, shades
from ldectl.specs import ExperimentSpec
from ldectl.specs.experiment import MaddpgSpec
from ldectl.specs.loading import to_yaml
from ldectl.store.registry import Registry

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def assert_real_png(path: Path) -> None:
    """A PNG with content: the signature, more than 10 kB, and more than one colour."""
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000, f"{path} is only {len(data)} bytes"
    pixels = matplotlib.image.imread(path)
    assert pixels.ndim == 3 and min(pixels.shape[:2]) > 200
    assert float(pixels[..., :3].var()) > 1e-3, "the image is a single colour"


def fake_training_log(run, seed: int, shift: float = 0.0, episodes: int = 60) -> None:
    rng = np.random.default_rng(seed)
    for episode in range(1, episodes + 1):
        swarm = -600 + 900 / (1 + np.exp(-(episode - 30 - shift) / 6)) + rng.normal(0, 40)
        run.append_metrics({"kind": "train", "episodes": episode, "frames": episode * 400, "swarm_reward": swarm,
                            "drone_reward": swarm / 9})
        if episode % 10 == 0:
            run.append_metrics({"kind": "eval", "frames": episode * 400, "episodes": episode,
                                "completion_rate": min(1.0, episode / 50), "collision_rate": max(0.0, 0.4 - episode / 150)})


def make_run(registry: Registry, seed: int, name: str, algorithm=None):
    spec = ExperimentSpec(seed=seed, name=name, **({"algorithm": algorithm} if algorithm else {}))
    return registry.new_run(spec_text=to_yaml(spec), name=name, algo=spec.algorithm.kind, scenario="s7",
                            formation="diamond-9", seed=seed)


def test_figures_only_draw():
    # report/ takes its data from the caller: drawing a figure evaluates nothing and reads no run
    code = ("import sys, ldectl.report.bars, ldectl.report.curves, ldectl.report.trajectory; "
            "print(sorted(m for m in sys.modules if m.startswith(('ldectl.evaluation', 'ldectl.store'))))")
    repo_root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=repo_root)
    assert result.stdout.strip() == "[]"


def test_palette_is_fixed_per_algorithm():
    for algo in ("lde-maddpg", "gat-maddpg", "maddpg", "mappo", "qmix", "coma", "tarmac", "roma", "straight", "apf", "cbf"):
        assert algo in ALGO_COLORS
    assert len(set(ALGO_COLORS.values())) == len(ALGO_COLORS)
    assert colors_for(["maddpg", "lde-maddpg"]) == [ALGO_COLORS["maddpg"], ALGO_COLORS["lde-maddpg"]]
    two = colors_for(["apf", "apf"])
    assert two[0] == ALGO_COLORS["apf"] and two[1] != two[0]
    assert shades("#000000", 1) == ["#000000"]


def test_plot_curves_overlays_runs_and_bands_seed_groups(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    for seed in range(3):
        fake_training_log(make_run(registry, seed, f"lde-s{seed}"), seed)
    fake_training_log(make_run(registry, 0, "maddpg-s0", MaddpgSpec()), 7, shift=15)
    out = tmp_path / "curves.png"
    result = invoke("plot", "curves", "lde-s0", "lde-s1", "lde-s2", "maddpg-s0", "--out", str(out), "--smooth", "3",
                    "--registry", str(registry.root), "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["out"] == str(out)
    assert_real_png(out)


def test_plot_curves_of_a_run_without_records_fails_cleanly(tmp_path):
    registry = Registry(tmp_path / "reg").open()
    make_run(registry, 0, "empty")
    result = invoke("plot", "curves", "empty", "--out", str(tmp_path / "c.png"), "--registry", str(registry.root))
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("Error: ") and "metrics.jsonl" in result.stderr


@pytest.mark.parametrize("view", ["3d", "top"])
def test_plot_trajectory(tmp_path, view):
    out = tmp_path / f"traj-{view}.png"
    result = invoke("plot", "trajectory", "apf", "--scenario", "s7", "--formation", "diamond-9", "--seed", "3",
                    "--view", view, "--out", str(out), "--device", "cpu", "--json")
    assert result.exit_code == 0, result.output
    written = json.loads(result.stdout)
    assert written["policy"] == "apf" and written["seed"] == 3 and written["steps"] > 10
    assert_real_png(out)


def test_plot_trajectory_gif(tmp_path):
    out = tmp_path / "traj.png"
    result = invoke("plot", "trajectory", "straight", "--scenario", "s5", "--view", "side", "--gif", "--frames", "4",
                    "--out", str(out), "--device", "cpu")
    assert result.exit_code == 0, result.output
    assert_real_png(out)
    gif = out.with_suffix(".gif")
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    from PIL import Image

    with Image.open(gif) as image:
        assert image.n_frames == 4


def test_plot_trajectory_rejects_a_bad_view(tmp_path):
    result = invoke("plot", "trajectory", "apf", "--view", "front", "--out", str(tmp_path / "t.png"))
    assert result.exit_code == 2
    assert "view 'front'" in result.stderr


def test_plot_bars_from_saved_compare_json(tmp_path):
    result = invoke("compare", "straight", "apf", "--scenario", "s2", "--episodes", "4", "--json")
    assert result.exit_code == 0, result.output
    saved = tmp_path / "compare.json"
    saved.write_text(result.stdout)
    out = tmp_path / "bars.png"
    drawn = invoke("plot", "bars", "--from", str(saved), "--out", str(out), "--metric", "collision_rate",
                   "--metric", "energy_kj")
    assert drawn.exit_code == 0, drawn.output
    assert_real_png(out)

    bad = invoke("plot", "bars", "--from", str(saved), "--out", str(out), "--metric", "nope")
    assert bad.exit_code == 2 and "metric nope" in bad.stderr


def test_plot_bars_per_scenario(tmp_path):
    from ldectl.evaluation.compare import CompareRequest, run_compare

    class Backend:  # per-scenario numbers without flying: rates that differ by controller
        def controller_names(self):
            return ("straight", "apf")

        def evaluate(self, entry, episode_set):
            rng = np.random.default_rng(len(entry.policy) * 100 + int(episode_set.scenario[1:]))
            base = 0.3 if entry.policy == "straight" else 0.05
            n = episode_set.episodes
            return {"collision_rate": rng.uniform(0, 2 * base, n), "completion_rate": rng.uniform(0.5, 1, n)}, entry.policy, None

    payload = run_compare(CompareRequest(["straight", "apf"], scenario="all-paper", episodes=5), backend=Backend(), n_boot=100)
    saved = tmp_path / "all-paper.json"
    saved.write_text(json.dumps(payload))
    out = tmp_path / "fig7.png"
    result = invoke("plot", "bars", "--from", str(saved), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert_real_png(out)


def test_plot_bars_rejects_other_json(tmp_path):
    saved = tmp_path / "x.json"
    saved.write_text(json.dumps({"schema_version": 1, "runs": []}))
    result = invoke("plot", "bars", "--from", str(saved), "--out", str(tmp_path / "b.png"))
    assert result.exit_code == 2 and "not a compare result" in result.stderr


def test_without_matplotlib_plot_commands_say_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` raise ImportError
    saved = tmp_path / "c.json"
    saved.write_text("{}")
    for args in (["plot", "bars", "--from", str(saved), "--out", "x.png"], ["plot", "curves", "x", "--out", "x.png"],
                 ["plot", "trajectory", "apf", "--out", "x.png"], ["compare", "apf", "--plot", "x.png"]):
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        line = result.stderr.strip().splitlines()[-1]
        assert line.startswith("Error: plotting needs matplotlib: ")
        assert line.endswith(": pip install 'ldectl[plot]'")
