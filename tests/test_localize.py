"""Scan-to-map matching (Z1) and the map→odom correction (Z2), without Zenoh."""

import math

import msgspec
import numpy as np
import pytest

from apfnav.common.localize import Localizer, compose, inverse
from apfnav.common.messages import Odometry
from apfnav.common.scenario import load_scenario
from apfnav.services.sim.lidar import LidarModel


def test_compose_and_inverse_undo_each_other():
    a, b = (1.0, -2.0, 0.7), (0.3, 0.4, -1.2)
    assert compose(a, inverse(a)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert compose(inverse(a), compose(a, b)) == pytest.approx(b, abs=1e-12)


@pytest.mark.parametrize(
    ("name", "x", "y", "theta"),
    [("corridor_walls", 4.6, 1.5, 0.1), ("room_door", 2.0, 2.0, 0.5), ("paper_obstacle", 2.0, 2.5, 0.0)],
)
def test_a_scan_from_a_drifted_pose_is_laid_back_on_the_map(name, x, y, theta):
    """A scan taken at the true pose, given with odometry 8 cm and 0.03 rad off: one match puts the robot
    back within 1.5 cm and 0.01 rad of the truth, and the correction carries later odometry with it."""
    scenario = load_scenario(name)
    scan = LidarModel(scenario).scan(0.0, x, y, theta)
    drifted = Odometry(stamp=0.0, x=x + 0.06, y=y - 0.05, theta=theta + 0.03)
    localizer = Localizer(scenario.obstacle_map())
    match = localizer.on_scan(scan, drifted)
    assert match.taken and match.inlier_share > 0.8
    assert math.hypot(match.x - x, match.y - y) < 0.015 and abs(match.theta - theta) < 0.01
    later = msgspec.structs.replace(
        drifted, x=drifted.x + 0.5 * math.cos(drifted.theta), y=drifted.y + 0.5 * math.sin(drifted.theta)
    )
    on_map = localizer.on_map(later)
    assert math.hypot(on_map[0] - (x + 0.5 * math.cos(theta)), on_map[1] - (y + 0.5 * math.sin(theta))) < 0.03


def test_a_scan_that_fits_nowhere_leaves_the_correction_as_it_was():
    """Returns off every surface (a world the map does not describe) are no match: the prior stands."""
    scenario = load_scenario("paper_obstacle")
    elsewhere = load_scenario("corridor_walls")
    scan = LidarModel(elsewhere).scan(0.0, 4.0, 1.5, 0.0)
    localizer = Localizer(scenario.obstacle_map())
    match = localizer.on_scan(scan, Odometry(stamp=0.0, x=2.0, y=2.5, theta=0.0))
    assert not match.taken
    assert localizer.correction == (0.0, 0.0, 0.0)
    assert np.isfinite([match.x, match.y, match.theta]).all()


def test_each_odometry_becomes_the_pose_on_the_map_once_and_a_new_episode_starts_afresh():
    """:class:`LocalizedOdometry`: without a map the pose is the odometry's; with one, the scan of a stamp is
    matched before its odometry is answered; a re-sent odometry gets the same answer; stamp 0 again
    forgets the correction."""
    from apfnav.common.localize import LocalizedOdometry

    scenario = load_scenario("paper_obstacle")
    x, y, theta = 2.0, 2.5, 0.0
    scan = LidarModel(scenario).scan(0.2, x, y, theta)
    drifted = Odometry(stamp=0.2, x=x + 0.06, y=y - 0.05, theta=theta + 0.03)
    localized = LocalizedOdometry()
    first = Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0)
    assert localized.on_odom(first) == first
    localized.on_map(scenario.obstacle_map())
    localized.on_scan(scan)
    pose = localized.on_odom(drifted)
    assert math.hypot(pose.x - x, pose.y - y) < 0.015 and (pose.v, pose.omega) == (drifted.v, drifted.omega)
    assert localized.on_odom(drifted) == pose  # re-sent: the same answer, the scan not matched twice
    later = msgspec.structs.replace(drifted, stamp=0.22)
    assert localized.on_odom(later).x == pytest.approx(pose.x)  # the correction carries on between scans
    again = localized.on_odom(Odometry(stamp=0.0, x=x + 0.06, y=y - 0.05, theta=theta + 0.03))
    assert (again.x, again.y) == pytest.approx((x + 0.06, y - 0.05))  # a new episode: the identity again


def test_drifting_odometry_misses_the_corridor_s_goal_and_the_localizer_brings_it_back():
    """next/drift_corridor (TurtleBot3-like drift, 2 % and a random walk), from the map: on odometry alone the
    robot stops 16 cm from the goal (its tolerance is 10 cm); localized, it meets the envelope and the pose
    it drives on is within 3 cm of the truth at the 95th percentile."""
    from apfnav.services.graph import GraphSettings, run_in_process
    from tests.envelope import envelope_violations

    scenario = load_scenario("next/drift_corridor")
    alone = run_in_process(scenario, GraphSettings(obstacles="map"))
    assert alone.final_position_error_m > scenario.expected.goal_tolerance_m
    assert alone.localization_error_m.p95 > 0.1
    localized = run_in_process(scenario, GraphSettings(obstacles="map", localize=True))
    assert envelope_violations(localized, scenario) == []
    assert localized.localization_error_m.p95 <= 0.03


#: The issue's TurtleBot3-like wheel odometry, as a scenario's table.
TURTLEBOT3_DRIFT = """
[odometry]
scale_error = 0.02
noise_m_per_sqrt_m = 0.01
heading_noise_rad_per_sqrt_m = 0.01
seed = 3
"""


def _drifting(name: str):
    from apfnav.common.scenario import parse_scenario, scenario_path

    return parse_scenario(scenario_path(name).read_text() + TURTLEBOT3_DRIFT, name, "toml")


def _map_sources():
    from apfnav.common.scenario import bundled_scenario_names

    for name in bundled_scenario_names():
        for mode in load_scenario(name).expected.modes:
            if mode != "scan":
                yield name, mode


@pytest.mark.slow
@pytest.mark.parametrize(("name", "mode"), list(_map_sources()))
def test_the_suite_with_turtlebot3_drift_meets_its_envelopes_once_localized(name, mode):
    """Issue 23's target: every suite scenario, with 2 % scale error and a random walk of 0.01 m and
    0.01 rad per √m, meets its envelope from the map and layered with the localizer, its localization
    error p95 within 3 cm."""
    from apfnav.services.graph import GraphSettings, run_in_process
    from tests.envelope import envelope_violations

    scenario = _drifting(name)
    summary = run_in_process(scenario, GraphSettings(obstacles=mode, localize=True))
    assert envelope_violations(summary, scenario) == []
    assert summary.localization_error_m.p95 <= 0.03
