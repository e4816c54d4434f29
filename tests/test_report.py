"""`ldectl report SWEEP.yaml --out DIR` on a small sweep trained for real (tiny budgets)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.store.registry import Registry

pytest.importorskip("matplotlib")
pytestmark = pytest.mark.usefixtures("one_thread")

SMOKE = Path(__file__).resolve().parents[1] / "sweeps" / "smoke.yaml"
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """Two learners, two reward presets and two swarm sizes: three runs (preset A and the size test share
    the LDE-MADDPG run); then one seed more in the file, never run, so one cell is missing."""
    tmp = tmp_path_factory.mktemp("report")
    data = yaml.safe_load(SMOKE.read_text())
    data["grids"] = {
        "comparison": {"role": "comparison", "axes": {"algorithm": ["lde-maddpg", "maddpg"], "seed": [0]},
                       "evaluate": [{"episodes": 4}, {"random": 2}]},
        "ablation": {"role": "ablation", "axes": {"reward": ["A", "E"]}, "evaluate": [{"episodes": 4}]},
        "generalisation": {"role": "generalisation", "axes": {"seed": [0]},
                           "evaluate": [{"formation": ["own", "rectangle-12"], "episodes": 2}]},
    }
    sweep, registry = tmp / "sweep.yaml", tmp / "registry"
    sweep.write_text(json.dumps(data))
    result = invoke("sweep", "run", str(sweep), "--registry", str(registry), "--json")
    assert result.exit_code == 0, result.output
    data["grids"]["comparison"]["axes"]["seed"] = [0, 1]
    sweep.write_text(json.dumps(data))
    out = tmp / "report"
    result = invoke("report", str(sweep), "--registry", str(registry), "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout), out, registry


def test_report_writes_every_figure_and_the_same_content_as_markdown_and_html(reported):
    payload, out, _ = reported
    figures = set(payload["figures"])
    assert {"scenario_bars.png", "random.png", "ablation.png", "generalisation.png", "aggregates.png", "profiles.png",
            "curves_comparison.png", "curves_ablation.png", "curves_generalisation.png"} <= figures
    for name in figures:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    markdown, html = (out / "report.md").read_text(), (out / "report.html").read_text()
    assert sum(line.startswith("|---") for line in markdown.splitlines()) == html.count("<table>") >= 8
    assert markdown.count("![") == html.count("<img ") == len(figures)
    for text in ("§V.E, Fig. 8", "§V.D, Fig. 7(a)", "straight (reference)", "apf (reference)", "preset E"):
        assert text in markdown and text in html.replace("&#x27;", "'")
    assert json.loads((out / "report.json").read_text())["sweep"] == "smoke"


def test_report_numbers_are_the_stored_evaluations_and_missing_cells_are_listed(reported):
    payload, _, registry = reported
    report = payload["report"]
    missing = report["cells"]["missing"]
    assert [(m["state"], m["label"].split(".")[2:4]) for m in missing] == [("pending", ["lde-maddpg", "seed1"]),
                                                                          ("pending", ["maddpg", "seed1"])]
    runs = {m["name"]: m for m in Registry(registry).list_runs()}
    lde = next(m for name, m in runs.items() if name.startswith("smoke.comparison.lde-maddpg.seed0"))
    own = next(e for e in lde["evals"] if not e["random"] and e["formation"] == "diamond-9" and e["episodes"] == 4)
    cell = report["comparison"]["per_scenario"]["tiny"]["lde-maddpg"]["collision_rate"]
    assert cell["per_seed"] == [own["summary"]["collision_rate"]] and cell["n_seeds"] == 1
    assert set(report["comparison"]["references"]["tiny"]) == {"straight", "apf"}
    assert report["comparison"]["series"] == ["lde-maddpg", "maddpg"]
    assert report["ablation"]["presets"] == ["A", "E"]
    general = report["generalisation"]
    assert general["drones"] == {"diamond-9": 9, "rectangle-12": 12}
    claims = {(c["subject"], c["metric"]): c for c in report["comparison"]["paper"] if c["part"] == "random"}
    assert claims[("lde-maddpg", "completion_rate")]["value"] == 0.975
    assert claims[("lde-maddpg", "completion_rate")]["ours"]["n_seeds"] == 1


def test_report_of_a_sweep_not_run_yet_lists_every_cell_as_missing(tmp_path):
    result = invoke("report", str(SMOKE), "--registry", str(tmp_path / "none"), "--out", str(tmp_path / "out"), "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)["report"]
    assert report["cells"]["finished"] == 0
    assert [m["state"] for m in report["cells"]["missing"]] == ["pending"] * 7
    assert "comparison" not in report and json.loads(result.stdout)["figures"] == []
    assert (tmp_path / "out" / "report.md").read_text().count("| pending |") == 7
