"""The APF's Zenoh shell: odometry in, desired pose out.

The obstacle map comes from the sim (a query at start for a late joiner, then
the ``<ns>/obstacles`` topic for updates); the goal from ``--scenario`` or the
``<ns>/goal`` topic (the newest wins). Until both are known, odometry is
counted and left unanswered (state ``waiting``).
"""

from __future__ import annotations

import argparse
import sys
import threading

import msgspec

from apfnav.common.codec import OBSTACLE_MAP_MAX_PAYLOAD_BYTES, Codec
from apfnav.common.keys import Keys
from apfnav.common.messages import Goal, ObstacleMap, Odometry
from apfnav.common.scenario import ScenarioError, load_scenario
from apfnav.common.service import ServiceShell
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.apf.core import ApfConfig, ApfPlanner

SERVICE = "apf"
ODOM = Codec(Odometry)
GOAL = Codec(Goal)
OBSTACLES = Codec(ObstacleMap, max_payload_bytes=OBSTACLE_MAP_MAX_PAYLOAD_BYTES)


class ApfService:
    def __init__(self, shell: ServiceShell, planner: ApfPlanner, goal: Goal | None) -> None:
        self.shell = shell
        self.planner = planner
        self._lock = threading.Lock()
        self._have_map = False
        keys = shell.keys
        self._desired = shell.publisher(keys.desired_pose)
        shell.subscribe(keys.obstacles, OBSTACLES, self.on_obstacles)
        shell.subscribe(keys.goal, GOAL, self.on_goal)
        if goal is not None:
            self.on_goal(goal)
        shell.subscribe(keys.odom, ODOM, self.on_odom)

    def on_obstacles(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            self.planner.set_obstacle_map(obstacle_map)
            self._have_map = True
        self._update_state()

    def on_goal(self, goal: Goal) -> None:
        with self._lock:
            self.planner.set_goal(goal)
        self._update_state()

    def _update_state(self) -> None:
        if self._have_map and self.planner.goal is not None:
            self.shell.set_state("running", f"{self.planner.obstacle_count} obstacles")
        else:
            missing = [what for what, ok in (("map", self._have_map), ("goal", self.planner.goal)) if not ok]
            self.shell.set_state("waiting", "waiting for " + " and ".join(missing))

    def on_odom(self, odom: Odometry) -> None:
        with self._lock:
            if not self._have_map or self.planner.goal is None:
                return
            desired = self.planner.step(odom)
        self._desired.put(desired)
        self.shell.note_stamp(odom.stamp)

    def fetch_map(self) -> None:
        """Query the sim's map until one arrives (the sim may start after us)."""
        while not self._have_map and not self.shell.stop_event.is_set():
            obstacle_map = self.shell.query_latest(self.shell.keys.obstacles, OBSTACLES, timeout_s=1.0)
            if obstacle_map is not None:
                self.on_obstacles(obstacle_map)
            else:
                self.shell.stop_event.wait(0.2)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", help="take the goal and robot radius from this scenario (file or name)")
    parser.add_argument("--robot-radius", type=float, help="body radius, m (default: scenario's, or 0.22)")
    parser.add_argument("--no-goal-factor", action="store_true", help="turn the Ge-Cui goal-distance factor off")
    parser.add_argument("--no-vortex", action="store_true", help="turn the goal-side vortex off")
    parser.add_argument("--no-stall-detection", action="store_true", help="never report a stall")
    add_connection_args(parser)


def config_from_args(args: argparse.Namespace, robot_radius_m: float, tolerance_m: float) -> ApfConfig:
    config = ApfConfig(robot_radius_m=robot_radius_m, goal_tolerance_m=tolerance_m)
    return msgspec.structs.replace(
        config,
        goal_factor=not args.no_goal_factor,
        vortex_gain=0.0 if args.no_vortex else config.vortex_gain,
        stall_detection=not args.no_stall_detection,
    )


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        options = options_from_args(args)
        keys = Keys(args.ns)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav apf: {exc}", file=sys.stderr)
        return 2
    radius = args.robot_radius or (scenario.robot_radius if scenario else 0.22)
    if not 0 < radius < 100:
        print(f"apfnav apf: --robot-radius {radius} must be in (0, 100) m", file=sys.stderr)
        return 2
    tolerance = scenario.goal_tolerance_m if scenario else 0.05
    planner = ApfPlanner(config_from_args(args, radius, tolerance))
    with ServiceShell(SERVICE, options, keys) as shell:
        shell.install_signal_handlers()
        service = ApfService(shell, planner, scenario.goal_message() if scenario else None)
        shell.start_status()
        service._update_state()
        service.fetch_map()
        shell.stop_event.wait()
    return 0
