"""``apfnav localize``: the robot's pose on the map, from its scans matched to the map (Z1)/(Z2).

Subscribes ``<ns>/obstacles`` (the map; fetched at start), ``<ns>/scan`` and ``<ns>/odom``; puts
``<ns>/map_pose`` (an Odometry in the map frame) for every odometry, its scan (the sim puts it first)
matched before it. The planner, the controller and the navigator take ``map_pose`` instead of ``odom``
when started ``--localized`` (``apfnav run --localize`` starts all of it). Until a map comes the pose is
the odometry's; a re-sent odometry gets the same pose again, so lockstep stays deterministic.
"""

from __future__ import annotations

import argparse
import threading

from apfnav.common.codec import OBSTACLE_MAP, ODOMETRY, SCAN
from apfnav.common.localize import LocalizedOdometry
from apfnav.common.messages import LaserScan, ObstacleMap, Odometry
from apfnav.common.service import ServiceSetup, ServiceShell, add_scenario_arguments, run_service
from apfnav.common.zenoh_session import add_connection_args

SERVICE = "localize"


class LocalizerService:
    """One robot's localizer over a service shell: odometry in, the pose on the map out."""

    def __init__(self, shell: ServiceShell, localized: LocalizedOdometry) -> None:
        self.shell = shell
        self.localized = localized
        self._lock = threading.Lock()
        keys = shell.keys
        self._out = shell.publisher(keys.map_pose)
        shell.set_state("waiting", "waiting for the map")
        shell.subscribe(keys.obstacles, OBSTACLE_MAP, self.on_map)
        shell.subscribe(keys.scan, SCAN, self.on_scan)
        shell.subscribe(keys.odom, ODOMETRY, self.on_odom)
        shell.fetch(keys.obstacles, OBSTACLE_MAP, self.on_map)

    def on_map(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            self.localized.on_map(obstacle_map)
        self.shell.set_state(
            "running", f"matching scans to a map of {len(obstacle_map.xs)} circles, {len(obstacle_map.wall_x1)} walls"
        )

    def on_scan(self, scan: LaserScan) -> None:
        with self._lock:
            self.localized.on_scan(scan)

    def on_odom(self, odom: Odometry) -> None:
        with self._lock:
            pose = self.localized.on_odom(odom)
        self._out.put(pose)
        self.shell.note_stamp(odom.stamp)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    def build(shell: ServiceShell, setup: ServiceSetup) -> LocalizerService:
        localized = LocalizedOdometry()
        if setup.scenario is not None:  # its map, as the sim will put it
            localized.on_map(setup.scenario.obstacle_map())
        return LocalizerService(shell, localized)

    return run_service(SERVICE, args, build)
