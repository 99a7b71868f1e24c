"""The Rerun bridge's pure converter: what it logs for the messages it is given."""

import pytest

pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) draws the scans")

from apfnav.common.messages import Odometry
from apfnav.common.scenario import load_scenario
from apfnav.services.rerun_bridge.core import BridgeCore
from apfnav.services.sim.lidar import LidarModel


def scan_rows(items):
    return [item for item in items if item.entity_path == "world/scan"]


def test_a_scan_re_sent_with_its_odometry_is_logged_once_and_a_new_episode_logs_it_again():
    lidar = LidarModel(load_scenario("paper_obstacle"))
    core = BridgeCore()
    odom = Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0)
    scan = lidar.scan(0.0, 1.0, 1.0, 0.0)
    first = scan_rows(core.on_odom(odom)) + scan_rows(core.on_scan(scan))
    again = scan_rows(core.on_odom(odom)) + scan_rows(core.on_scan(scan))  # lockstep re-sends odom k and its scan
    assert len(first) == 1 and again == []
    later = lidar.scan(0.2, 1.1, 1.0, 0.0)
    core.on_odom(Odometry(stamp=0.2, x=1.1, y=1.0, theta=0.0))
    assert len(scan_rows(core.on_scan(later))) == 1
    core.on_odom(odom)  # sim time back to 0: a new episode, whose first scan is news
    assert len(scan_rows(core.on_scan(scan))) == 1


def test_the_target_is_logged_when_it_changes_and_zones_waypoints_feedback_and_layout_are_drawn():
    import rerun.blueprint as rrb

    from apfnav.common.messages import Goal, NavigationFeedback
    from apfnav.services.rerun_bridge.core import blueprint, scenario_items

    core = BridgeCore(0.22)
    first = Goal(x=5.0, y=1.0, goal_id="a" * 32, waypoints=4, decided_s=0.0, lockstep=True)
    assert [i.entity_path for i in core.on_goal(first)] == ["world/goal", "events"]
    assert core.on_goal(Goal(x=5.0, y=1.0, goal_id="a" * 32, waypoints=4, decided_s=0.02, lockstep=True)) == []
    ended = core.on_goal(Goal(x=1.0, y=1.0, goal_id="a" * 32, waypoint=3, waypoints=4, status="succeeded"))
    assert [i.entity_path for i in ended] == ["events"]  # a goal's end is an event, not a new point
    paths = [i.entity_path for i in scenario_items(load_scenario("mission_square"))]
    assert paths == ["world/waypoints"]
    assert [i.entity_path for i in scenario_items(load_scenario("speed_zone"))] == ["world/speed_zones/0"]
    assert all(i.static for i in scenario_items(load_scenario("keepout_detour")))
    feedback = NavigationFeedback("a" * 32, 1.0, 0.0, 0.0, 0.0, 0, 4, 3.5, 1.0, estimated_time_remaining_s=14.0)
    plots = [i.entity_path for i in core.on_feedback(feedback)]
    assert plots == ["plots/navigation/distance_remaining", "plots/navigation/time_remaining"]
    assert isinstance(blueprint(), rrb.Blueprint)


def test_tracks_are_discs_with_their_ids_and_a_second_of_velocity_and_none_clears_them():
    import rerun as rr

    from apfnav.common.messages import TrackedMover, Tracks

    core = BridgeCore()
    mover = TrackedMover(id=7, x=1.0, y=2.0, vx=0.3, vy=-0.1, radius=0.25, covariance=[0.0] * 16)
    items = core.on_tracks(Tracks(stamp=1.2, tracks=[mover]))
    assert [i.entity_path for i in items] == ["world/tracks", "world/tracks/velocity"]
    assert all(i.time_s == 1.2 for i in items)
    points, arrows = items[0].archetype, items[1].archetype
    assert isinstance(points, rr.Points2D) and isinstance(arrows, rr.Arrows2D)
    cleared = core.on_tracks(Tracks(stamp=1.4))
    assert [i.entity_path for i in cleared] == ["world/tracks"] and isinstance(cleared[0].archetype, rr.Clear)
