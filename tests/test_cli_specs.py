"""The spec commands in-process: validate, formations, scenarios, spec schema; exit codes, Error lines, JSON."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner, Result

from ldectl import __version__
from ldectl.cli.exit_codes import ExitCode
from ldectl.cli.main import app
from ldectl.specs import shipped_names
from ldectl.specs.loading import library_dir
from ldectl.specs.scenario import DroneSpec

PAPER_FORMATIONS = ("triangle-10", "square-12", "cross-9", "diamond-9", "rectangle-8", "rectangle-12")
SHIPPED_FILES = [library_dir(w) / f"{n}.yaml" for w in ("scenarios", "formations") for n in shipped_names(w)]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def invoke(*args: str) -> Result:
    """Run ``ldectl ARGS`` in-process; no command may ever print a traceback unless asked."""
    result = CliRunner().invoke(app, list(args))
    if "--debug" not in args:
        assert "Traceback" not in result.output, result.output
        assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    return result


def invoke_json(*args: str) -> dict:
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.stderr
    body = json.loads(result.stdout)  # exactly one JSON object, nothing else on stdout
    assert body["schema_version"] == 1
    return body


def error_lines(result: Result) -> list[str]:
    lines = result.stderr.splitlines()
    assert lines and all(line.startswith("Error: ") for line in lines), result.stderr
    return lines


def write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def shipped_text(which: str, name: str) -> str:
    return (library_dir(which) / f"{name}.yaml").read_text(encoding="utf-8")


# --- basics -------------------------------------------------------------------


def test_version() -> None:
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.stdout.strip() == f"ldectl {__version__}"


def test_validate_needs_a_path() -> None:
    assert invoke("validate").exit_code == ExitCode.USAGE


# --- formations ---------------------------------------------------------------


def test_formations_list_json_names_the_paper_formations() -> None:
    rows = invoke_json("formations", "list")["formations"]
    by_name = {row["name"]: row for row in rows}
    assert set(PAPER_FORMATIONS) <= set(by_name)
    assert all(set(row) == {"name", "kind", "count", "description"} for row in rows)
    assert [by_name[n]["count"] for n in PAPER_FORMATIONS] == [10, 12, 9, 9, 8, 12]


@pytest.mark.parametrize("name", PAPER_FORMATIONS)
def test_formations_show_json(name: str) -> None:
    body = invoke_json("formations", "show", name)
    assert {"name", "kind", "count", "spacing", "slots", "min_slot_distance_m", "spec"} <= set(body)
    slots = np.asarray(body["slots"])
    assert body["name"] == name
    assert slots.shape == (body["count"], 3)
    gaps = np.linalg.norm(slots[:, None] - slots[None], axis=-1) + np.diag(np.full(len(slots), np.inf))
    assert gaps.min() >= DroneSpec().safe_distance
    assert body["min_slot_distance_m"] == pytest.approx(gaps.min(), abs=1e-5)
    np.testing.assert_allclose(slots.mean(axis=0), 0.0, atol=1e-5)
    assert body["spec"]["kind"] == body["kind"] and body["spec"]["spacing"] == body["spacing"]
    assert "yaw_deg" in body["spec"] and "plane" in body["spec"]  # resolved: defaults filled in


def test_formations_show_text_and_path(tmp_path: Path) -> None:
    path = write(tmp_path, "mine.yaml", "kind: wedge\ncount: 5\n")
    result = invoke("formations", "show", path)
    assert result.exit_code == 0, result.stderr
    assert "mine (wedge)" in result.stdout and "5 slots" in result.stdout
    assert "half_angle_deg: 45.0" in result.stdout  # the default, filled in
    assert invoke_json("formations", "show", path)["name"] == "mine"


def test_formations_list_text() -> None:
    result = invoke("formations", "list")
    assert result.exit_code == 0
    assert all(name in result.stdout for name in PAPER_FORMATIONS)


def test_formations_show_unknown_name() -> None:
    result = invoke("formations", "show", "hexagon-7")
    assert result.exit_code == ExitCode.INVALID_SPEC
    (line,) = error_lines(result)
    assert "hexagon-7" in line and "diamond-9" in line
    assert result.stdout == ""


def test_formations_show_refuses_a_scenario_file() -> None:
    result = invoke("formations", "show", str(library_dir("scenarios") / "s1.yaml"))
    assert result.exit_code == ExitCode.INVALID_SPEC
    assert "scenario file, not a formation" in error_lines(result)[0]


# --- scenarios ----------------------------------------------------------------


def test_scenarios_list_json() -> None:
    rows = {row["name"]: row for row in invoke_json("scenarios", "list")["scenarios"]}
    assert {f"s{k}" for k in range(1, 10)} | {"random"} <= set(rows)
    assert all(set(row) == {"name", "kind", "obstacles", "dynamic", "physics", "description"} for row in rows.values())
    assert rows["random"]["obstacles"] == "1-4" and rows["random"]["dynamic"] is True
    assert [rows[f"s{k}"]["obstacles"] for k in range(1, 10)] == [1, 2, 3, 4, 1, 3, 3, 3, 3]
    assert [rows[f"s{k}"]["dynamic"] for k in range(1, 10)] == [False] * 4 + [True] * 5


def test_scenarios_show_json_reports_motion_and_peak_speed() -> None:
    body = invoke_json("scenarios", "show", "s7")
    assert (body["name"], body["kind"]) == ("s7", "fixed")
    motions = [(ob["motion"], ob["peak_speed_m_s"]) for ob in body["obstacles"]]
    assert motions[0] == ("static", 0.0) and motions[2] == ("static", 0.0)
    assert motions[1][0] == "harmonic" and motions[1][1] == pytest.approx(8 * 0.2 * np.pi, abs=1e-5)
    assert all(set(ob) == {"position", "radius", "motion", "peak_speed_m_s"} for ob in body["obstacles"])
    spec = body["spec"]
    assert spec["episode"]["dt"] == 0.1 and spec["drone"]["safe_distance"] == 2.0 and spec["reward"]["preset"] == "A"


def test_scenarios_show_random_gives_generator() -> None:
    body = invoke_json("scenarios", "show", "random")
    assert body["kind"] == "random" and body["obstacles"] == []
    assert body["generator"]["count_min"] == 1 and body["generator"]["count_max"] == 4
    text = invoke("scenarios", "show", "random").stdout
    assert "Random obstacle generator" in text and "corridor_start" in text


def test_scenarios_show_text_flags_fast_obstacles() -> None:
    result = invoke("scenarios", "show", "s7")
    assert result.exit_code == 0
    assert "harmonic" in result.stdout and "above the paper's" in result.stdout
    assert "Resolved spec" in result.stdout and "sense_radius: 10.0" in result.stdout


# --- plots ----------------------------------------------------------------------


@pytest.mark.parametrize("group,name", [("formations", "diamond-9"), ("scenarios", "s9"), ("scenarios", "random")])
def test_plot_writes_a_png(tmp_path: Path, group: str, name: str) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / f"{name}.png"
    result = invoke(group, "show", name, "--plot", str(out), "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["name"] == name
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_plot_without_matplotlib_is_a_usage_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` raise ImportError
    result = invoke("scenarios", "show", "s1", "--plot", str(tmp_path / "x.png"))
    assert result.exit_code == ExitCode.USAGE
    (line,) = error_lines(result)
    assert line.startswith("Error: --plot needs matplotlib: ")
    assert line.endswith(": pip install 'ldectl[plot]'")


def test_plot_into_a_missing_folder(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    result = invoke("formations", "show", "cross-9", "--plot", str(tmp_path / "no" / "such" / "x.png"))
    assert result.exit_code == ExitCode.USAGE
    assert "cannot write the plot" in error_lines(result)[0]


# --- spec schema ----------------------------------------------------------------


@pytest.mark.parametrize("kind", ["scenario", "formation", "experiment"])
def test_spec_schema(kind: str) -> None:
    result = invoke("spec", "schema", kind)
    assert result.exit_code == 0
    schema = json.loads(result.stdout)
    assert schema["title"] == f"ldectl {kind} spec" and "$defs" in schema
    wrapped = invoke_json("spec", "schema", kind)
    assert wrapped["kind"] == kind and wrapped["schema"] == schema


def test_spec_schema_unknown_kind() -> None:
    assert invoke("spec", "schema", "swarm").exit_code == ExitCode.USAGE


# --- validate -------------------------------------------------------------------


def test_validate_every_shipped_file() -> None:
    result = invoke("validate", *map(str, SHIPPED_FILES))
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == len(SHIPPED_FILES)
    assert all(line.startswith("OK ") for line in lines)
    assert result.stderr == ""


def test_validate_folders_json() -> None:
    body = invoke_json("validate", str(library_dir("scenarios")), str(library_dir("formations")))
    files = body["files"]
    assert len(files) == len(SHIPPED_FILES)
    assert all(set(f) == {"path", "kind", "ok", "error"} and f["ok"] and f["error"] is None for f in files)
    assert {f["kind"] for f in files} == {"scenario", "formation"}


INVALID = [
    # (name, base file, edit, text the Error line must hold)
    ("unknown-key", ("scenarios", "s7"), lambda t: t + "colour: red\n", "colour: unknown field"),
    ("unknown-nested-key", ("scenarios", "s7"), lambda t: t + "drone: {v_maxx: 3}\n", "drone.v_maxx: unknown field"),
    ("wrong-type", ("scenarios", "s1"), lambda t: t + "episode: {dt: fast}\n", "episode.dt: Input should be a valid number"),
    ("negative-radius", ("scenarios", "s7"), lambda t: t.replace("[30, 50, 60]", "[30, 50, 60]\n    radius: -2"),
     "obstacles.2.radius: Input should be greater than 0"),
    ("outside-airspace", ("scenarios", "s1"), lambda t: t.replace("[30, 30, 60]", "[30, 30, 160]"),
     "obstacles.0.position: position [30.0, 30.0, 160.0] lies outside the airspace"),
    ("overlapping-slots", ("formations", "diamond-9"), lambda t: t + "spacing: 0.2\n", "spacing: slots 0.2 m apart overlap"),
    ("bad-formation-kind", ("formations", "cross-9"), lambda t: t.replace("kind: cross", "kind: star"),
     "kind: unknown kind 'star'"),
]


@pytest.mark.parametrize("name,base,edit,expected", INVALID, ids=[case[0] for case in INVALID])
def test_validate_invalid_spec_exits_3_naming_the_field(tmp_path: Path, name: str, base: tuple, edit, expected: str) -> None:
    text = edit(shipped_text(*base))
    assert text != shipped_text(*base)
    path = write(tmp_path, f"{name}.yaml", text)
    result = invoke("validate", path)
    assert result.exit_code == ExitCode.INVALID_SPEC
    (line,) = error_lines(result)
    assert line.startswith(f"Error: {path}: ")
    assert expected in line, line
    assert result.stdout == ""


def test_malformed_yaml_exits_3_with_line(tmp_path: Path) -> None:
    path = write(tmp_path, "broken.yaml", shipped_text("scenarios", "s2").replace("[50, 30, 60]", "[50, 30, 60"))
    result = invoke("validate", path)
    assert result.exit_code == ExitCode.INVALID_SPEC
    (line,) = error_lines(result)
    assert f"Error: {path}: line " in line and "column" in line and "malformed YAML" in line


def test_missing_file(tmp_path: Path) -> None:
    result = invoke("validate", str(tmp_path / "nowhere.yaml"))
    assert result.exit_code == ExitCode.INVALID_SPEC
    assert error_lines(result) == [f"Error: {tmp_path / 'nowhere.yaml'}: file not found: check the path"]


def test_validate_checks_all_and_reports_each(tmp_path: Path) -> None:
    good = str(library_dir("scenarios") / "s1.yaml")
    bad = write(tmp_path, "bad.yaml", "obstacles: [{position: [1, 2, 3], radius: -5}]\n")
    missing = str(tmp_path / "missing.yaml")
    result = invoke("validate", bad, good, missing)
    assert result.exit_code == ExitCode.INVALID_SPEC
    assert result.stdout == f"OK {good} (scenario)\n"
    assert len(error_lines(result)) == 2
    body = json.loads(invoke("validate", bad, good, missing, "--json").stdout)
    expected = [(bad, "scenario", False), (good, "scenario", True), (missing, None, False)]
    assert [(f["path"], f["kind"], f["ok"]) for f in body["files"]] == expected
    assert "obstacles.0.radius" in body["files"][0]["error"]


def test_validate_experiment_checks_the_pair(tmp_path: Path) -> None:
    write(tmp_path, "huge.yaml", "kind: line\ncount: 4\nspacing: 70\n")  # 210 m wide
    ok = write(tmp_path, "ok.yaml", "scenario: s7\nformation: diamond-9\nalgorithm: {kind: maddpg}\n")
    too_big = write(tmp_path, "too-big.yaml", "scenario: s1\nformation: huge.yaml\n")
    result = invoke("validate", ok, too_big)
    assert result.exit_code == ExitCode.INVALID_SPEC
    assert result.stdout == f"OK {ok} (experiment)\n"
    (line,) = error_lines(result)
    assert line.startswith(f"Error: {too_big}: formation: ") and "outside the airspace" in line


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    path = write(tmp_path, "bad.yaml", "goal: [1, 2, 900]\n")
    result = invoke("--debug", "validate", path)
    assert result.exit_code == ExitCode.INVALID_SPEC
    assert "Traceback" in result.stderr and f"Error: {path}: goal: " in result.stderr


# --- property: hostile input never gives a traceback -----------------------------

YAMLISH = st.text(alphabet=st.sampled_from(list(":-[]{},#&*!|>'\"%@`? \n\t.0123456789eE+_kindspacigrobtelmw")), max_size=200)


def _validate_text(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.yaml"
        path.write_bytes(data)
        result = invoke("validate", str(path))  # asserts: no traceback, no stray exception
        assert result.exit_code in (0, 3), result.output
        if result.exit_code == 3:
            error_lines(result)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=300), YAMLISH).map(lambda t: t.encode("utf-8")) | st.binary(max_size=200))
def test_arbitrary_text_never_tracebacks(data: bytes) -> None:
    _validate_text(data)


MANGLE_CHARS = st.sampled_from(list(":-[]{},#&*!|>'\" \n.0123456789ax"))


@st.composite
def mangled_shipped_file(draw: st.DrawFn) -> bytes:
    text = draw(st.sampled_from(SHIPPED_FILES)).read_text(encoding="utf-8")
    for _ in range(draw(st.integers(1, 6))):
        at = draw(st.integers(0, len(text)))
        if draw(st.booleans()) and text:
            text = text[:at] + text[at + draw(st.integers(1, 8)) :]
        else:
            text = text[:at] + draw(st.text(alphabet=MANGLE_CHARS, min_size=1, max_size=6)) + text[at:]
    return text.encode("utf-8")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mangled_shipped_file())
def test_mangled_shipped_files_never_traceback(data: bytes) -> None:
    _validate_text(data)
