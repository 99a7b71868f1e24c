"""The cores closed in one process (lockstep semantics) meet the suite's envelopes."""

import pytest

from apfnav.common.scenario import bundled_scenario_dir, bundled_scenario_names, load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from tests.envelope import envelope_violations, motion_of

NO_REMEDY_NEEDED = ["paper_no_obstacle", "paper_obstacle", "narrow_gap"]


SUITE_MODES = [(name, mode) for name in bundled_scenario_names() for mode in load_scenario(name).expected.modes]
ORIGINAL_FIVE = ["paper_no_obstacle", "paper_obstacle", "goal_near_obstacle", "narrow_gap", "u_trap"]


@pytest.mark.parametrize(("name", "mode"), SUITE_MODES)
def test_scenario_meets_its_envelope_with_the_remedies_on(name, mode):
    scenario = load_scenario(name)
    summary = run_in_process(scenario, GraphSettings(obstacles=mode))
    assert envelope_violations(summary, scenario) == []


@pytest.mark.parametrize("name", ORIGINAL_FIVE)
def test_scan_mode_keeps_the_map_modes_clearance_within_three_centimetres(name):
    scenario = load_scenario(name)
    by_map, by_scan = (run_in_process(scenario, GraphSettings(obstacles=mode)) for mode in ("map", "scan"))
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
def test_room_door_needs_a_route_and_today_stalls_against_the_near_wall(mode):
    """Not in the suite yet (next/): the field alone cannot find the door. This says what it does now."""
    scenario = load_scenario(bundled_scenario_dir() / "next" / "room_door.toml")
    summary = run_in_process(scenario, GraphSettings(obstacles=mode))
    assert summary.outcome == "stalled" and summary.collisions == 0
    assert summary.final_x < 3.0 - scenario.robot_radius + 0.01  # outside the room, before its west wall


@pytest.mark.parametrize("name", NO_REMEDY_NEEDED)
def test_scenario_meets_its_envelope_with_the_plain_khatib_field(name):
    scenario = load_scenario(name)
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert envelope_violations(summary, scenario) == []


def test_goal_near_an_obstacle_needs_the_goal_factor():
    scenario = load_scenario("goal_near_obstacle")
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert summary.outcome == "stalled"
    assert summary.final_position_error_m > 0.15  # settles short of the goal, as GNRON predicts


def test_the_paper_scenario_matches_design_numbers():
    summary = run_in_process(load_scenario("paper_obstacle"))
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
