"""The controller's Zenoh shell: desired pose + odometry in, cmd_vel out, under the navigator's target.

The target (``<ns>/goal``) is paired with each odometry as the planner pairs it
(:class:`~apfnav.common.episode.TargetPairing`); with no goal to drive, every odometry is answered with a
stop (``waiting`` before any goal, ``stopping`` after one ended).

A desired pose answers odometry k; the command is computed from that same
odometry k (kept in a short buffer by stamp), so the result does not depend on
which of the two messages arrived first, which keeps lockstep deterministic.
While the planner is gone (its liveliness token vanished) every odometry is
answered with a stop (state ``holding``), so the robot halts at once instead
of waiting for the sim's command timeout. The collision monitor takes the map
the way the planner does, and the scan whatever the obstacle source (the safety
layer: a map can be wrong).
"""

from __future__ import annotations

import argparse
import threading

from apfnav.common.codec import DESIRED_POSE, GOAL, OBSTACLE_MAP, ODOMETRY, SCAN, TRACKS
from apfnav.common.episode import TargetPairing
from apfnav.common.messages import DesiredPose, Goal, LaserScan, ObstacleMap, Odometry, Tracks, Twist
from apfnav.common.obstacles import ObstacleSource
from apfnav.common.service import ServiceSetup, ServiceShell, add_member_arguments, run_service, zones_of
from apfnav.common.settings import obstacles_of, struct_from_args
from apfnav.services.fleet import FleetDispatch, RobotShell, add_fleet_arguments, names_a_fleet, run_fleet_member
from apfnav.services.lyapunov.core import CommandMatcher, Controller, ControllerSettings, monitor_feed

SERVICE = "lyapunov"


class LyapunovService:
    def __init__(self, shell: ServiceShell, controller: Controller, planner: str, obstacles: ObstacleSource) -> None:
        self.shell = shell
        self.matcher = CommandMatcher(controller)
        self.planner = planner
        self._lock = threading.Lock()
        self._targets = TargetPairing(self._answer)
        self.feed = monitor_feed(controller.monitor, obstacles)
        keys = shell.keys
        self._cmd = shell.publisher(keys.cmd_vel)
        shell.set_state("waiting", "waiting for a goal")
        shell.subscribe(keys.goal, GOAL, self._targets.take_target)
        if self.feed.wants_map:
            shell.subscribe(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
            shell.fetch(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
        if self.feed.wants_scan:
            shell.subscribe(keys.scan, SCAN, self.on_scan)
            shell.subscribe(keys.tracks, TRACKS, self.on_tracks)
        shell.watch_alive(self.on_alive)
        shell.subscribe(keys.pose, ODOMETRY, self._targets.take_odom)
        shell.subscribe(keys.desired_pose, DESIRED_POSE, self.on_desired)
        shell.fetch(keys.goal, GOAL, self._targets.take_target)

    def on_obstacles(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            self.feed.on_map(obstacle_map)

    def on_alive(self, service: str, alive: bool) -> None:
        if service != self.planner:
            return
        with self._lock:
            self.matcher.planner_alive = alive
        if not alive:
            self.shell.set_state("holding", f"planner {service} is gone: holding the robot")
        elif self.matcher.controller.goal is not None:
            self.shell.set_state("running", "planner back")

    def on_scan(self, scan: LaserScan) -> None:
        with self._lock:
            self.feed.on_scan(scan)

    def on_tracks(self, tracks: Tracks) -> None:
        with self._lock:
            self.matcher.on_tracks(tracks)

    def _answer(self, odom: Odometry, target: Goal, changed: bool) -> None:
        with self._lock:
            if changed:
                self.matcher.set_goal(target)
            self.feed.on_odom(odom)
            command = self.matcher.on_odom(odom)
        if changed:
            where = f"goal ({target.x:.2f}, {target.y:.2f})"
            self.shell.set_state(
                "running" if target.drives else "waiting", where if target.drives else f"goal {target.status}"
            )
        self._publish(command)

    def on_desired(self, desired: DesiredPose) -> None:
        with self._lock:
            command = self.matcher.on_desired(desired)
        self._publish(command)

    def _publish(self, command: Twist | None) -> None:
        if command is None:
            return
        self._cmd.put(command)
        if command.state != "holding":
            self.shell.note_stamp(command.stamp)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_member_arguments(parser, ControllerSettings)
    add_fleet_arguments(parser)


def main(args: argparse.Namespace) -> int:
    settings = struct_from_args(ControllerSettings, args, profile=args.profile)

    def build(shell: ServiceShell, setup: ServiceSetup) -> LyapunovService:
        controller = settings.controller(setup.robot_radius_m, zones_of(setup))
        return LyapunovService(shell, controller, settings.planner, obstacles_of(args))

    if names_a_fleet(args):
        return run_fleet_controller(args, settings)
    return run_service(SERVICE, args, build)


def run_fleet_controller(args: argparse.Namespace, settings: ControllerSettings) -> int:
    """One controller per robot this process serves, each following its robot's planner; their collision
    monitors see the other robots through the process's fleet table, as the planners do."""

    def build(shell: RobotShell, setup: ServiceSetup, dispatch: FleetDispatch) -> LyapunovService:
        neighbours = dispatch.fleet_table(setup.robot_radius_m).neighbours(shell.name)
        controller = settings.controller(setup.robot_radius_m, zones_of(setup), neighbours)
        return LyapunovService(shell, controller, settings.planner, obstacles_of(args))  # type: ignore[arg-type]

    return run_fleet_member(SERVICE, args, build)
