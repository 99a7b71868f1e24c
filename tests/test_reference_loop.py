"""The cores closed in one process (lockstep semantics) meet the suite's envelopes."""

import json
from functools import cache
from pathlib import Path

import pytest

from apfnav.common.messages import RunSummary
from apfnav.common.scenario import bundled_scenario_names, load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from tests.envelope import envelope_violations, motion_of

NO_REMEDY_NEEDED = ["paper_no_obstacle", "paper_obstacle", "narrow_gap"]


SUITE_MODES = [(name, mode) for name in bundled_scenario_names() for mode in load_scenario(name).expected.modes]
ORIGINAL_FIVE = ["paper_no_obstacle", "paper_obstacle", "goal_near_obstacle", "narrow_gap", "u_trap"]


#: Where the suite needs a route (a trap, a door, a keep-out zone across the line) the paper's field cannot do it.
NEEDS_A_ROUTE = {"u_trap", "room_door", "keepout_detour"}
#: Not a public scenario (../shared has none without a route): apfnav's own, beside the tests.
NO_ROUTE = str(Path(__file__).parent / "scenarios" / "wall_gap_too_narrow.toml")
PAPER_GOLDEN = json.loads((Path(__file__).parent / "golden" / "paper_profile_summaries.json").read_text())


@cache
def run(name: str, mode: str, profile: str) -> RunSummary:
    """One lockstep run of the suite (cached: several tests look at the same run)."""
    return run_in_process(load_scenario(name), GraphSettings.of_profile(profile, mode))  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "mode"), SUITE_MODES)
def test_scenario_meets_its_envelope_with_the_default_profile(name, mode):
    assert GraphSettings().profile == "smooth"
    assert envelope_violations(run(name, mode, "smooth"), load_scenario(name)) == []


@pytest.mark.parametrize(("name", "mode"), [(n, m) for n, m in SUITE_MODES if n not in NEEDS_A_ROUTE])
def test_scenario_meets_its_envelope_with_the_paper_profile(name, mode):
    assert envelope_violations(run(name, mode, "paper"), load_scenario(name), "paper") == []


@pytest.mark.parametrize("key", sorted(PAPER_GOLDEN["records"][0]["summaries"]))
def test_the_paper_profile_is_bit_identical_to_the_field_before_profiles(key):
    """Bit for bit as 05dc5aa on a machine of one of the recorded kinds (their last bits differ: see the
    file's ``_about``); on a kind with no record yet, tests/golden/record.py makes one from 05dc5aa."""
    name, mode = key.split("/")
    now = motion_of(run(name, mode, "paper"))
    records = [record["summaries"][key] for record in PAPER_GOLDEN["records"]]
    if not any({field: now[field] for field in golden} == golden for golden in records):
        assert {field: now[field] for field in records[0]} == records[0]  # shows what differs


@pytest.mark.parametrize(("name", "mode"), SUITE_MODES)
def test_the_default_profile_never_stops_to_spin(name, mode):
    """stop_turn_events: |v| < 0.05 m/s with |ω| > 1 rad/s farther than 0.3 m from the goal."""
    assert run(name, mode, "smooth").stop_turn_events == 0


@pytest.mark.parametrize(("name", "mode"), [("paper_obstacle", "map"), ("paper_obstacle", "scan"), ("u_trap", "map")])
def test_the_default_profile_keeps_a_quarter_metre_where_there_is_room(name, mode):
    smooth, paper = run(name, mode, "smooth"), run(name, mode, "paper")
    assert smooth.min_clearance_m >= 0.25 > paper.min_clearance_m


@pytest.mark.parametrize(("name", "mode"), [(n, m) for n, m in SUITE_MODES if n not in NEEDS_A_ROUTE])
def test_the_default_profile_takes_at_most_a_fifth_longer_than_the_paper(name, mode):
    smooth, paper = run(name, mode, "smooth"), run(name, mode, "paper")
    if paper.outcome == "reached":
        assert smooth.time_to_goal_s <= 1.2 * paper.time_to_goal_s


@pytest.mark.parametrize("mode", ["map", "scan"])
def test_a_wall_without_a_wide_enough_gap_is_reported_unreachable_within_a_second(mode):
    summary = run(NO_ROUTE, mode, "smooth")
    assert envelope_violations(summary, load_scenario(NO_ROUTE)) == []
    assert summary.outcome == "unreachable" and summary.sim_time_s <= 1.0 and summary.collisions == 0
    assert "no route" in summary.detail and "0.44 m" in summary.detail
    assert run(NO_ROUTE, mode, "paper").outcome == "stalled"  # the field alone: 8 s against the wall


def test_a_goal_inside_an_obstacle_is_refused_at_once():
    import msgspec

    from apfnav.common.scenario import GoalSpec

    scenario = load_scenario("paper_obstacle")
    inside = msgspec.structs.replace(scenario, goal=GoalSpec(x=2.6, y=2.8))  # in the sphere at (2.5, 2.75)
    summary = run_in_process(inside, GraphSettings())
    assert summary.outcome == "unreachable" and summary.sim_time_s == 0.0
    assert "inside an obstacle" in summary.detail and summary.path_length_m == 0.0


@pytest.mark.parametrize("name", ORIGINAL_FIVE)
def test_scan_mode_keeps_the_map_modes_clearance_within_three_centimetres(name):
    """(S4): one representative per object gives the paper's field from the scan what it has from the map."""
    by_map, by_scan = (run(name, mode, "paper") for mode in ("map", "scan"))
    assert by_scan.outcome == by_map.outcome
    if by_map.outcome == "reached" and by_map.min_clearance_m is not None:
        assert abs(by_scan.min_clearance_m - by_map.min_clearance_m) <= 0.03


def test_the_mover_is_hit_from_the_map_and_avoided_from_the_scan():
    """The control experiment: the map does not list movers, so only the scan can avoid one."""
    scenario = load_scenario("crossing_mover")
    by_map = run_in_process(scenario, GraphSettings(obstacles="map"))
    assert by_map.outcome == "collision" and "mover" in by_map.detail
    by_scan = run_in_process(scenario, GraphSettings(obstacles="scan"))
    assert by_scan.outcome == "reached" and by_scan.collisions == 0


def test_scan_mode_with_noise_is_bit_identical_twice():
    scenario = load_scenario("crossing_mover")
    assert scenario.lidar.noise_std_m > 0
    first, second = (run_in_process(scenario, GraphSettings(obstacles="scan")) for _ in range(2))
    assert motion_of(first) == motion_of(second)


@pytest.mark.parametrize("mode", ["map", "scan"])
def test_room_door_needs_a_route_the_field_alone_stalls_against_the_near_wall(mode):
    scenario = load_scenario("room_door")
    summary = run("room_door", mode, "paper")
    assert summary.outcome == "stalled" and summary.collisions == 0
    assert summary.final_x < 3.0 - scenario.robot_radius + 0.01  # outside the room, before its west wall
    assert run("room_door", mode, "smooth").outcome == "reached"


@pytest.mark.parametrize("name", NO_REMEDY_NEEDED)
def test_scenario_meets_its_envelope_with_the_plain_khatib_field(name):
    scenario = load_scenario(name)
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert envelope_violations(summary, scenario, "paper") == []


def test_goal_near_an_obstacle_needs_the_goal_factor():
    scenario = load_scenario("goal_near_obstacle")
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert summary.outcome == "stalled"
    assert summary.final_position_error_m > 0.15  # settles short of the goal, as GNRON predicts


def test_the_paper_scenario_matches_design_numbers():
    summary = run("paper_obstacle", "map", "paper")
    assert 20.0 < summary.time_to_goal_s < 24.0
    assert 1.10 < summary.path_length_m / load_scenario("paper_obstacle").straight_line_m < 1.18
    assert 0.11 < summary.min_clearance_m < 0.15


@pytest.mark.parametrize("rate_hz", [10, 20, 30])
def test_slower_odometry_still_reaches_the_goal_with_k1_scheduled(rate_hz):
    """A TurtleBot3 sends odometry at about 30 Hz; without (L6) 20 Hz chatters at the goal and times out."""
    from apfnav.services.sim.core import SimConfig

    scenario = load_scenario("paper_obstacle")
    summary = run_in_process(scenario, GraphSettings(sim=SimConfig(rate_hz=rate_hz)))
    assert envelope_violations(summary, scenario) == []
