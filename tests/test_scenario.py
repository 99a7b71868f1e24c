"""Scenario files: the shipped suite loads, and a bad file is refused naming file and field."""

import json
import re
from pathlib import Path

import msgspec
import pytest

from apfnav.common.scenario import (
    ScenarioError,
    bundled_fleet_names,
    bundled_scenario_dir,
    bundled_scenario_names,
    load_scenario,
)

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
def test_the_repo_copy_of_the_suite_is_in_sync_with_shared_next_included():
    """Every shared scenario is in the repo with the same bytes: in the suite once apfnav can run it,
    in next/ until then; nothing waits in the repo's next/ that shared has not."""
    ours_dir = bundled_scenario_dir()
    shared = {p.name: p.read_bytes() for p in [*SHARED_SUITE.glob("*.toml"), *SHARED_SUITE.glob("next/*.toml")]}
    ours = {p.name: p.read_bytes() for p in [*ours_dir.glob("*.toml"), *ours_dir.glob("next/*.toml")]}
    assert ours == shared
    assert {p.name for p in ours_dir.glob("next/*.toml")} <= {p.name for p in SHARED_SUITE.glob("next/*.toml")}
    assert {p.name for p in SHARED_SUITE.glob("*.toml")} <= {p.name for p in ours_dir.glob("*.toml")}


def test_the_suite_has_walls_and_movers_and_next_holds_what_cannot_run_yet():
    assert {"corridor_walls", "crossing_mover"} <= set(bundled_scenario_names())
    assert load_scenario("crossing_mover").expected.modes == ("scan", "layered")  # layered has the scan's layer
    assert load_scenario("corridor_walls").expected.modes == ("map", "scan", "layered")
    assert len(load_scenario("room_door").walls) == 5  # in the suite since routes (issue 13)
    assert {"fleet_swap2", "fleet_cross4", "fleet_circle8"} <= set(bundled_fleet_names())  # since issue 14
    assert not set(bundled_fleet_names()) & set(bundled_scenario_names())
    with pytest.raises(ScenarioError, match="a fleet of 2 robots; this command runs one robot"):
        load_scenario("fleet_swap2")


WORLD = GOOD + """
[[walls]]
x1 = 2.0
y1 = 0.5
x2 = 2.0
y2 = 3.0
"""


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("[[walls]]\nx1 = 3.0\ny1 = 3.0\nx2 = 3.0\ny2 = 3.0\n", r"wall 1 has zero length - at `\$.walls\[1\]`"),
        ("[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\n", r"mover 0 needs one of vx/vy, waypoints.*it has none"),
        (
            "[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\nvx = 0.1\nwaypoints = [[3.0, 4.0]]\nspeed = 0.1\n",
            r"mover 0 .*more than one",
        ),
        ("[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\nvx = 0.1\ngoal = [3.0, 4.0]\nspeed = 0.1\n", r"more than one"),
        ("[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\ngoal = [3.0, 4.0]\n", r"a pedestrian's goal needs a speed"),
        ("[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\ngoal = [3.0, 40.0]\nspeed = 0.3\n", r"goal does not fit"),
        ("[[movers]]\nx = 2.1\ny = 2.0\nradius = 0.2\nvy = 0.1\n", r"mover 0 starts inside wall 0 - at `\$.movers"),
        ("[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\nwaypoints = [[3.0, 4.0]]\n", r"waypoints need a speed"),
        ("[[walls]]\nx1 = 0.5\ny1 = 1.0\nx2 = 1.5\ny2 = 1.0\n", r"start overlaps wall 1"),
        ("[lidar]\nrange_min_m = 4.0\n", r"range_min_m must be below range_max_m"),
    ],
)
def test_bad_walls_movers_and_lidar_are_refused_naming_the_field(tmp_path, extra, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(write(tmp_path, WORLD + extra))


def test_walls_go_on_the_map_and_movers_never_do(tmp_path):
    scenario = load_scenario(write(tmp_path, WORLD + "[[movers]]\nx = 3.0\ny = 3.0\nradius = 0.2\nvy = 0.1\n"))
    obstacle_map = scenario.obstacle_map()
    assert (obstacle_map.wall_x1, obstacle_map.wall_y2) == ([2.0], [3.0])
    assert obstacle_map.xs == [] and len(scenario.movers) == 1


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


def test_the_scenario_format_page_names_every_field_the_parser_takes():
    """docs/contract/scenarios.md is the format's reference: each field of every table is on it."""
    import typing

    from apfnav.common import scenario

    page = (Path(__file__).resolve().parents[1] / "docs" / "contract" / "scenarios.md").read_text()
    seen: set[type] = set()
    missing: list[str] = []

    def walk(struct: type) -> None:
        if not (isinstance(struct, type) and issubclass(struct, msgspec.Struct)) or struct in seen:
            return
        seen.add(struct)
        hints = typing.get_type_hints(struct)
        for field in msgspec.structs.fields(struct):
            if not re.search(rf"\b{field.name}\b", page):
                missing.append(f"{struct.__name__}.{field.name}")
            for arg in typing.get_args(hints[field.name]) or (hints[field.name],):
                for inner in typing.get_args(arg) or (arg,):
                    walk(inner)

    walk(scenario.Scenario)
    walk(scenario.Fleet)
    assert len(seen) >= 10 and missing == []


def test_a_mission_s_copy_with_another_time_limit_keeps_its_goal_from_the_last_waypoint():
    mission = load_scenario("mission_square")
    copy = msgspec.structs.replace(mission, time_limit_s=5.0)
    assert copy.time_limit_s == 5.0 and copy.goal == mission.goal and copy.waypoints == mission.waypoints
    last = mission.waypoints[-1]
    assert (mission.goal.x, mission.goal.y) == (last.x, last.y)
    with pytest.raises(ValueError, match="not both"):  # another goal beside the waypoints is still refused
        msgspec.structs.replace(mission, goal=msgspec.structs.replace(mission.goal, x=last.x + 1.0))
