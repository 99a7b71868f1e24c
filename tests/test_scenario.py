"""Scenario files: the shipped suite loads, and a bad file is refused naming file and field."""

import json
from pathlib import Path

import pytest

from apfnav.common.scenario import ScenarioError, bundled_scenario_dir, bundled_scenario_names, load_scenario

SHARED_SUITE = Path(__file__).resolve().parents[2] / "shared" / "scenarios"

GOOD = """
name = "t"
[workspace]
x_min = 0.0
x_max = 5.0
y_min = 0.0
y_max = 5.0
[start]
x = 1.0
y = 1.0
[goal]
x = 4.0
y = 4.0
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_shipped_scenario_loads_with_its_expected_envelope():
    names = bundled_scenario_names()
    assert {"paper_obstacle", "paper_no_obstacle", "narrow_gap", "goal_near_obstacle", "u_trap"} <= set(names)
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name and scenario.expected is not None


@pytest.mark.skipif(not SHARED_SUITE.is_dir(), reason="../shared/scenarios is not beside this checkout")
def test_the_repo_copy_of_the_suite_is_in_sync_with_shared():
    shared = {p.name: p.read_bytes() for p in SHARED_SUITE.glob("*.toml")}
    ours = {p.name: p.read_bytes() for p in bundled_scenario_dir().glob("*.toml")}
    assert ours == shared


def test_defaults_are_the_waffle_pi_and_two_minutes(tmp_path):
    scenario = load_scenario(write(tmp_path, GOOD))
    assert scenario.robot_radius == 0.22 and scenario.time_limit_s == 120.0 and scenario.obstacles == []


def test_json_with_the_same_fields_is_accepted(tmp_path):
    toml_scenario = load_scenario("paper_obstacle")
    import msgspec

    path = write(tmp_path, json.dumps(msgspec.to_builtins(toml_scenario)), "s.json")
    assert load_scenario(path) == toml_scenario


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (GOOD.replace("x_max = 5.0", 'x_max = "five"'), "$.workspace.x_max"),
        (GOOD.replace("[goal]\nx = 4.0\ny = 4.0", ""), "goal"),
        (GOOD + "\n[[obstacles]]\nx = 3.0\ny = 3.0\nradius = -0.5\n", "$.obstacles[0].radius"),
        (GOOD + "\n[[obstacles]]\nx = 3.0\ny = 3.0\nradious = 0.5\n", "radious"),
        (GOOD.replace("x_min = 0.0", "x_min = 9.0"), "x_min < x_max"),
        (GOOD.replace("[start]\nx = 1.0", "[start]\nx = 7.0"), "$.start"),
        (GOOD + "\n[[obstacles]]\nx = 1.0\ny = 1.0\nradius = 0.3\n", "$.obstacles[0]"),
        (GOOD + "\ntime_limit_s = nan\n", "time_limit_s"),
        (GOOD + '\n[expected]\noutcome = "flying"\n', "$.expected.outcome"),
    ],
    ids=[
        "wrong-type",
        "missing-goal",
        "negative-radius",
        "unknown-field",
        "inverted-workspace",
        "start-outside",
        "start-in-obstacle",
        "nan-limit",
        "bad-outcome",
    ],
)
def test_a_bad_file_is_refused_naming_the_file_and_the_field(tmp_path, text, field):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert field in str(info.value)


def test_invalid_toml_and_missing_files_are_refused_clearly(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "name = [unclosed"))
    with pytest.raises(ScenarioError, match="cannot read scenario.*shipped scenarios: .*paper_obstacle"):
        load_scenario(tmp_path / "missing.toml")
