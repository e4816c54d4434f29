"""Spec models and loading: shipped files, formation geometry, error paths, docs generated from the models, packaging."""

from __future__ import annotations

import importlib.util
import math
import re
import shutil
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldectl.cli.exit_codes import ExitCode
from ldectl.errors import SpecError
from ldectl.specs import check_pair, formation_adapter, load_formation, load_scenario, scenario_adapter, shipped_names
from ldectl.specs.base import SPEC_VERSION
from ldectl.specs.describe import formation_summary, is_dynamic, obstacle_count, scenario_rows, spec_schema
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.loading import build, detect_kind, library_dir, load_file, parse_yaml_text, resolve_path, to_yaml
from ldectl.specs.scenario import DroneSpec
from ldectl.specs.validate import validate_paths

ROOT = Path(__file__).resolve().parents[1]
SAFE_DISTANCE = DroneSpec().safe_distance
PAPER_FORMATIONS = {"triangle-10": 10, "square-12": 12, "cross-9": 9, "diamond-9": 9, "rectangle-8": 8, "rectangle-12": 12}
PAPER_SCENARIOS = [f"s{k}" for k in range(1, 9)]


def spec_error(text: str, kind: str | None = None) -> SpecError:
    """The SpecError that parsing and validating ``text`` raises."""
    with pytest.raises(SpecError) as info:
        data = parse_yaml_text(text, "t.yaml")
        build(data, kind or detect_kind(data, "t.yaml"), "t.yaml")
    return info.value


# --- shipped files ------------------------------------------------------------


@pytest.mark.parametrize("which", ["scenarios", "formations"])
def test_every_shipped_file_loads_and_round_trips(which: str) -> None:
    names = shipped_names(which)
    assert names
    for name in names:
        kind, spec = load_file(library_dir(which) / f"{name}.yaml")
        assert kind == which[:-1]
        assert spec.name == name
        assert spec.spec_version == SPEC_VERSION
        again = build(parse_yaml_text(to_yaml(spec), name), kind, name)
        assert again == spec, name


def test_shipped_names_cover_the_paper() -> None:
    assert set(PAPER_FORMATIONS) <= set(shipped_names("formations"))
    assert set(PAPER_SCENARIOS) | {"s9", "random"} <= set(shipped_names("scenarios"))


def test_top_level_folders_are_the_shipped_ones() -> None:
    for which in ("scenarios", "formations"):
        assert sorted(p.stem for p in (ROOT / which).glob("*.yaml")) == shipped_names(which)


@pytest.mark.parametrize("name,count", sorted(PAPER_FORMATIONS.items()))
def test_paper_formation_counts(name: str, count: int) -> None:
    spec = load_formation(name)
    assert spec.n_slots == count
    assert spec.min_slot_distance() >= SAFE_DISTANCE


def test_every_shipped_pair_can_be_flown() -> None:
    formations = [load_formation(n) for n in shipped_names("formations")]
    for name in shipped_names("scenarios"):
        scenario = load_scenario(name)
        for formation in formations:
            check_pair(scenario, formation, where=f"{name} + {formation.name}")


def test_paper_scenarios_match_spec_table() -> None:
    static = {"s1": 1, "s2": 2, "s3": 3, "s4": 4}
    for name in PAPER_SCENARIOS + ["s9"]:
        spec = load_scenario(name)
        assert spec.goal == (60.0, 60.0, 120.0)
        assert all(ob.radius == 5.0 for ob in spec.obstacles)
        assert is_dynamic(spec) == (name not in static)
        if name in static:
            assert obstacle_count(spec) == static[name]
    s7 = load_scenario("s7")
    assert s7.obstacles[1].peak_speed() == pytest.approx(8 * 0.2 * math.pi)  # A·ω, above the paper's 1.5 m/s
    assert obstacle_count(load_scenario("random")) == "1-4"


# --- formation geometry -------------------------------------------------------

# (kind, extra fields, expected N) for several N per kind
GEOMETRY = [
    ("triangle", {"rows": 1}, 1),
    ("triangle", {"rows": 4}, 10),
    ("triangle", {"rows": 7}, 28),
    ("square", {"side": 2}, 4),
    ("square", {"side": 4}, 12),
    ("square", {"side": 6}, 20),
    ("square", {"side": 4, "filled": True}, 16),
    ("square", {"side": 5, "filled": True}, 25),
    ("cross", {"arm": 0}, 1),
    ("cross", {"arm": 2}, 9),
    ("cross", {"arm": 5}, 21),
    ("diamond", {"width": 1}, 1),
    ("diamond", {"width": 3}, 9),
    ("diamond", {"width": 5}, 25),
    ("rectangle", {"rows": 2, "cols": 4}, 8),
    ("rectangle", {"rows": 3, "cols": 4}, 12),
    ("rectangle", {"rows": 1, "cols": 7}, 7),
    ("grid", {"count": 1}, 1),
    ("grid", {"count": 7}, 7),
    ("grid", {"count": 64}, 64),
    ("line", {"count": 2}, 2),
    ("line", {"count": 11}, 11),
    ("wedge", {"count": 1}, 1),
    ("wedge", {"count": 6}, 6),
    ("wedge", {"count": 15}, 15),
    ("circle", {"count": 2}, 2),
    ("circle", {"count": 16}, 16),
    ("circle", {"count": 40}, 40),
    ("shell", {"count": 2}, 2),
    ("shell", {"count": 40}, 40),
    ("shell", {"count": 64}, 64),
    ("points", {"points": [[0, 0, 0], [4, 0, 0], [0, 4, 3]]}, 3),
]


POSES = {"flat": {}, "yawed": {"yaw_deg": 30.0}, "vertical": {"plane": "vertical", "yaw_deg": 90.0}}


@pytest.mark.parametrize("kind,extra,count", GEOMETRY, ids=[f"{k}-{n}" for k, _, n in GEOMETRY])
@pytest.mark.parametrize("pose", list(POSES.values()), ids=list(POSES))
def test_formation_geometry(kind: str, extra: dict, count: int, pose: dict) -> None:
    spec = formation_adapter.validate_python({"kind": kind, **extra, **pose})
    slots = spec.slot_offsets()
    assert slots.shape == (count, 3)
    assert spec.n_slots == count
    np.testing.assert_allclose(slots.mean(axis=0), 0.0, atol=1e-9)  # centred: the formation centre is the goal
    if count > 1:
        assert spec.min_slot_distance() >= SAFE_DISTANCE
        brute = np.linalg.norm(slots[:, None] - slots[None], axis=-1) + np.diag(np.full(count, np.inf))
        assert spec.min_slot_distance() == pytest.approx(brute.min())
    else:
        assert math.isinf(spec.min_slot_distance())
    if pose.get("plane") != "vertical" and kind not in ("points", "shell"):
        assert np.all(slots[:, 2] == 0.0)


def test_every_formation_kind_is_covered() -> None:
    from ldectl.specs.formation import FORMATION_KINDS

    assert {kind for kind, _, _ in GEOMETRY} == set(FORMATION_KINDS)


def test_spacing_scales_the_shape() -> None:
    small = formation_adapter.validate_python({"kind": "diamond", "spacing": 2.5})
    big = formation_adapter.validate_python({"kind": "diamond", "spacing": 5.0})
    np.testing.assert_allclose(big.slot_offsets(), 2.0 * small.slot_offsets())
    assert big.min_slot_distance() == pytest.approx(5.0)


def test_large_formation_min_distance_is_cheap() -> None:
    spec = formation_adapter.validate_python({"kind": "square", "side": 64, "filled": True})
    assert spec.n_slots == 4096
    assert spec.min_slot_distance() == pytest.approx(spec.spacing)


def test_summary_slots_are_the_offsets() -> None:
    spec = load_formation("diamond-9")
    summary = formation_summary(spec, "diamond-9")
    np.testing.assert_allclose(summary["slots"], spec.slot_offsets(), atol=1e-6)
    assert summary["min_slot_distance_m"] == pytest.approx(spec.spacing)


# --- error messages: the user's field path ------------------------------------


@pytest.mark.parametrize(
    "text,where,words",
    [
        ("obstacles:\n  - position: [30, 30, 60]\n    radius: -1\n", "obstacles.0.radius", "greater than 0"),
        ("obstacles:\n  - position: [30, 30, 60]\n    motion: {kind: harmonic, amplitude: -1, omega: 1}\n",
         "obstacles.0.motion.amplitude", "greater than or equal"),
        ("obstacles:\n  - position: [30, 30, 60]\n    motion: {kind: spiral}\n", "obstacles.0.motion.kind", "kind 'spiral'"),
        ("obstacles:\n  - position: [30, 30, 60]\n    motion: {amplitude: 1}\n", "obstacles.0.motion.kind", "missing"),
        ("obstacles:\n  - position: [300, 30, 60]\n", "obstacles.0.position", "outside the airspace"),
        ("obstacles:\n  - position: [1, 1, 1]\n", "obstacles.0.position", "covers the spawn point"),
        ("obstacles:\n  - position: [30, 30]\n", "obstacles.0.position.2", "required"),
        ("goal: [10, 10, 500]\n", "goal", "outside the airspace"),
        ("goal: [10, 10, .nan]\n", "goal.2", "finite"),
        ("drone: {v_min: 20}\n", "drone.v_min", "exceeds v_max"),
        ("drone: {sense_radius: far}\n", "drone.sense_radius", "valid number"),
        ("airspace: {high: [0, 0, 0]}\n", "airspace.high", "must exceed"),
        ("kind: random\ngenerator: {count_min: 5}\n", "generator.count_min", "exceeds maximum"),
        ("kind: cube\n", "kind", "unknown kind 'cube'"),
        ("colour: red\n", "colour", "unknown field"),
        ("linear: 1\n", "linear", "unknown field"),  # a key spelled like a union tag is still the user's key
        ("fixed: 1\n", "fixed", "unknown field"),
        ("obstacles:\n  - {position: [30, 30, 60], fixed: 1}\n", "obstacles.0.fixed", "unknown field"),
        ("kind: diamond\nspacing: 0.1\n", "spacing", "overlap"),
        ("kind: diamond\nwidth: wide\n", "width", "valid integer"),
        ("width: 3\n", "kind", "give one of 'triangle'"),
        ("kind: grid\n", "count", "required"),
        ("kind: points\npoints: [[0, 0, 0], [0, 0, 0.1]]\n", "points", "overlap"),
        ("kind: points\npoints: [[0, 0, 0], [0, 0]]\n", "points.1.2", "required"),
        ("scenario:\n  obstacles: [{position: [30, 30, 60], radius: -1}]\n", "scenario.obstacles.0.radius", "greater than 0"),
        ("formation: {kind: points, points: [[0, 0, 0], [0, 0, 0]]}\n", "formation.points", "overlap"),
        ("scenario: 5\n", "scenario", "shipped name, a path"),
        ("algorithm: {kind: maddpg, gamma: 5}\n", "algorithm.gamma", "less than or equal to 1"),
        ("algorithm: {kind: gat-maddpg, beta: 0.3}\n", "algorithm.beta", "less than or equal to 0"),
        ("seed: -1\n", "seed", "greater than or equal to 0"),
        ("1: 2\n", "1", "Keys should be strings"),
    ],
)
def test_error_names_the_users_field(text: str, where: str, words: str) -> None:
    exc = spec_error(text)
    assert exc.what == "t.yaml"
    assert exc.where == where, exc.line()
    assert words in exc.fix, exc.line()


@pytest.mark.parametrize(
    "text,where",
    [
        ("a: [1, 2\n", "line 2, column 1"),
        ("a: b: c\n", "line 1, column 5"),
        ("a: 1\nb: 'open\n", "line 3, column 1"),
        ("a: 1\nb: 2024-13-45\n", "line 2, column 4"),  # the safe constructor's ValueError, located
        ("a: \x01\n", "line 1, column 4"),
        ("a: !!python/object:os.system {}\n", "line 1, column 4"),
    ],
)
def test_malformed_yaml_gives_line_and_column(text: str, where: str) -> None:
    exc = spec_error(text)
    assert exc.where == where
    assert "YAML" in exc.fix


def test_deep_nesting_is_a_spec_error() -> None:
    exc = spec_error("[" * 1500 + "]" * 1500)
    assert "deep" in exc.fix


def test_empty_and_non_mapping_files() -> None:
    assert "empty" in spec_error("").fix
    assert "mapping" in spec_error("- 1\n- 2\n").fix
    assert "mapping" in spec_error("just text\n").fix


def test_kind_detection() -> None:
    assert detect_kind({"kind": "diamond"}, "x") == "formation"
    assert detect_kind({"width": 3}, "x") == "formation"
    assert detect_kind({"kind": "random"}, "x") == "scenario"
    assert detect_kind({"obstacles": []}, "x") == "scenario"
    assert detect_kind({}, "x") == "scenario"
    assert detect_kind({"seed": 1}, "x") == "experiment"
    assert detect_kind({"scenario": "s1"}, "x") == "experiment"


def test_to_yaml_writes_vectors_on_one_line() -> None:
    text = to_yaml(load_scenario("s1"))
    assert "goal: [60.0, 60.0, 120.0]" in text
    assert "!!" not in text


# --- name lookup and experiments ----------------------------------------------


def test_resolve_path(tmp_path: Path) -> None:
    assert resolve_path("s7", "scenarios") == library_dir("scenarios") / "s7.yaml"
    with pytest.raises(SpecError, match="not a shipped name") as info:
        resolve_path("s77", "scenarios")
    assert "s7" in info.value.fix
    with pytest.raises(SpecError, match="file not found"):
        resolve_path(str(tmp_path / "nope.yaml"), "scenarios")
    (tmp_path / "mine.yaml").write_text("kind: line\ncount: 3\n")
    assert resolve_path("mine.yaml", "formations", base_dir=tmp_path) == tmp_path / "mine.yaml"


def test_experiment_references_resolve_from_its_folder(tmp_path: Path) -> None:
    sub = tmp_path / "exp"
    sub.mkdir()
    (sub / "wide.yaml").write_text("kind: line\ncount: 4\nspacing: 70\n")  # 210 m wide: cannot fit in the 150 m airspace
    (sub / "ok.yaml").write_text("kind: line\ncount: 4\n")
    (sub / "good.yaml").write_text("scenario: s1\nformation: ok.yaml\n")
    (sub / "too-wide.yaml").write_text("scenario: s1\nformation: wide.yaml\n")
    (sub / "dangling.yaml").write_text("scenario: s1\nformation: missing.yaml\n")
    (sub / "bad-ref.yaml").write_text("scenario: s1\nformation: too-wide.yaml\n")
    checks = {Path(c.path).name: c for c in validate_paths([sub])}
    assert checks["good.yaml"].ok and checks["good.yaml"].kind == "experiment"
    assert "formation: slot" in checks["too-wide.yaml"].error and "outside the airspace" in checks["too-wide.yaml"].error
    assert "formation: missing.yaml: file not found" in checks["dangling.yaml"].error
    assert "looks like" not in checks["bad-ref.yaml"].error and not checks["bad-ref.yaml"].ok


def test_validate_paths_reports_each_file(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    checks = validate_paths([library_dir("scenarios") / "s1.yaml", tmp_path / "nope.yaml", tmp_path / "empty"])
    assert [c.ok for c in checks] == [True, False, False]
    assert checks[1].kind is None and "file not found" in checks[1].error
    assert "no YAML files" in checks[2].error
    s1 = str(library_dir("scenarios") / "s1.yaml")
    assert checks[0].as_json() == {"path": s1, "kind": "scenario", "ok": True, "error": None}


def test_default_experiment_is_the_papers_training_setup() -> None:
    spec = ExperimentSpec()
    assert (spec.scenario, spec.formation, spec.algorithm.kind) == ("s7", "diamond-9", "lde-maddpg")


# --- schemas and listings -----------------------------------------------------


@pytest.mark.parametrize("kind", ["scenario", "formation", "experiment"])
def test_schema_for_each_kind(kind: str) -> None:
    schema = spec_schema(kind)
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert "$defs" in schema and ("properties" in schema or "oneOf" in schema)


def test_scenario_rows() -> None:
    rows = {r["name"]: r for r in scenario_rows()}
    assert rows["random"] == {**rows["random"], "kind": "random", "obstacles": "1-4", "dynamic": True}
    assert rows["s3"]["obstacles"] == 3 and rows["s3"]["dynamic"] is False


# --- docs read their numbers from the models ----------------------------------


def _load_script():
    spec = importlib.util.spec_from_file_location("gen_defaults_table", ROOT / "scripts" / "gen_defaults_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_defaults_table_matches_the_models() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- defaults-table:start -->\n(.*?)<!-- defaults-table:end -->", readme, re.S)
    assert found, "README.md lost its defaults-table markers"
    assert found.group(1) == _load_script().defaults_table(), "regenerate: python scripts/gen_defaults_table.py"


def test_defaults_table_rows_are_real_defaults() -> None:
    table = _load_script().defaults_table()
    assert "| formation | `spacing` | `4.0` |" in table
    assert "| scenario | `goal` | `[60.0, 60.0, 120.0]` |" in table
    rows = table.splitlines()[2:]
    assert rows and all(re.search(r"\bours\b", row, re.I) for row in rows)


def test_readme_exit_code_table_matches_the_enum() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| (\d+) \| `([A-Z_]+)` \|", readme, re.M))
    assert {int(k): v for k, v in rows.items()} == {code.value: code.name for code in ExitCode}


def test_readme_examples_validate(tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```yaml\n(.*?)```", readme, re.S)
    assert len(blocks) >= 3
    for block in blocks:
        name = re.match(r"# (\S+\.ya?ml)\n", block)
        assert name, f"a README YAML example needs a `# file.yaml` first line:\n{block}"
        (tmp_path / name.group(1)).write_text(block)
    checks = validate_paths([tmp_path])
    assert [c.error for c in checks if not c.ok] == []
    assert {c.kind for c in checks} == {"scenario", "formation", "experiment"}


# --- packaging: shipped specs reach a non-editable install --------------------


def _can_build_without_isolation() -> bool:
    try:
        version = tuple(int(p) for p in metadata.version("setuptools").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    has_wheel = importlib.util.find_spec("wheel") is not None
    return version >= (70, 1) or (version >= (68, 0) and has_wheel)  # bdist_wheel moved into setuptools in 70.1


def test_wheel_contains_the_shipped_specs(tmp_path: Path) -> None:
    """Build the wheel from a copy of the sources (seconds: no deps, no isolation) and look inside."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "ldectl", src / "ldectl", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "dist"), str(src)]
    if _can_build_without_isolation():
        cmd.insert(4, "--no-build-isolation")
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("ldectl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "ldectl/library/scenarios/s7.yaml" in names
    assert "ldectl/library/formations/diamond-9.yaml" in names
    for which in ("scenarios", "formations"):
        assert {f"ldectl/library/{which}/{n}.yaml" for n in shipped_names(which)} <= names


# --- property: min slot distance -----------------------------------------------


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(*[st.integers(-40, 40)] * 3), min_size=2, max_size=30, unique=True))
def test_min_slot_distance_matches_brute_force(points: list[tuple[int, int, int]]) -> None:
    pts = np.asarray(points, dtype=float)
    brute = (np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.diag(np.full(len(pts), np.inf))).min()
    try:
        spec = formation_adapter.validate_python({"kind": "points", "points": points})
    except Exception as exc:  # overlapping points are rejected, and only those
        assert brute < DroneSpec().collision_distance, exc
        return
    assert spec.min_slot_distance() == pytest.approx(brute)


def test_scenario_adapter_kinds() -> None:
    assert scenario_adapter.validate_python({}).kind == "fixed"
    assert scenario_adapter.validate_python({"kind": "random"}).kind == "random"


def test_held_out_evaluations_fly_as_many_episodes_as_eval_by_default() -> None:
    # The eval_episodes description promises it; `best` is then picked on the sample size it is reported on.
    from ldectl.evaluation.policies import DEFAULT_EPISODES

    assert ExperimentSpec().training.eval_episodes == DEFAULT_EPISODES


def test_critic_lookahead_parts_are_given_once() -> None:
    from pydantic import ValidationError

    spec = ExperimentSpec.model_validate({"algorithm": {"kind": "maddpg", "critic_lookahead": ["neighbours"]}})
    assert spec.algorithm.critic_lookahead == ["neighbours"]
    with pytest.raises(ValidationError, match="repeats an entry"):
        ExperimentSpec.model_validate({"algorithm": {"kind": "lde-maddpg", "critic_lookahead": ["slot", "slot"]}})


def test_gat_maddpg_has_no_local_reward_choice() -> None:
    # No local critic: the replay keeps the task's r_i (docs/task.md#reward), and `own` is refused rather than silently unused.
    from pydantic import ValidationError

    assert ExperimentSpec.model_validate({"algorithm": {"kind": "gat-maddpg"}}).algorithm.local_reward == "shared"
    with pytest.raises(ValidationError):
        ExperimentSpec.model_validate({"algorithm": {"kind": "gat-maddpg", "local_reward": "own"}})
