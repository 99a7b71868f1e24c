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
