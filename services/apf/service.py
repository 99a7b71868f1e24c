"""The APF's Zenoh shell: odometry in, desired pose out.

With ``--obstacles map`` (the default) the obstacle map comes from the sim (a
query at start, for a late joiner, then the ``<ns>/obstacles`` topic for
updates); with ``--obstacles scan`` the planner never reads the map (it neither
subscribes to nor queries ``<ns>/obstacles``) and takes its obstacles from
``<ns>/scan`` alone ((S1)–(S5) of :mod:`apfnav.common.scan`). The goal is the navigator's target on
``<ns>/goal`` (also queried at start), paired with each odometry by
:class:`~apfnav.common.episode.TargetPairing` (in lockstep odometry k waits for the target decided at
k − 1). Until the map and a target to drive to are known, odometry is left unanswered (state
``waiting``). A stall is reported in the status (state ``stalled``) and in every desired pose
from then on; so is an unreachable goal (state ``unreachable``, with the reason). With routes (the default profile) the
route is put on ``<ns>/route`` whenever it changes; from the scan, its grid covers
the scenario's workspace, or without one a box round robot and goal.
"""

from __future__ import annotations

import argparse
import threading

from apfnav.common.codec import GOAL, OBSTACLE_MAP, ODOMETRY, SCAN
from apfnav.common.episode import TargetPairing
from apfnav.common.messages import Goal, LaserScan, ObstacleMap, Odometry
from apfnav.common.service import ServiceSetup, ServiceShell, add_member_arguments, run_service, zones_of
from apfnav.common.settings import obstacles_of, struct_from_args
from apfnav.services.apf.core import PlannerSettings, Planning
from apfnav.services.fleet import FleetDispatch, RobotShell, add_fleet_arguments, names_a_fleet, run_fleet_member

SERVICE = "apf"


class ApfService:
    def __init__(self, shell: ServiceShell, planning: Planning) -> None:
        self.shell = shell
        self.planning = planning
        self.planner = planning.planner
        self._lock = threading.Lock()
        self._stalled = False
        self._unreachable = ""
        self._targets = TargetPairing(self._answer)
        feed, keys = planning.feed, shell.keys
        self._desired = shell.publisher(keys.desired_pose)
        self._route = shell.publisher(keys.route) if self.planner.route is not None else None
        self._tracks = shell.publisher(keys.tracks) if self.planner.movers is not None else None
        if feed.wants_map:
            shell.subscribe(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
        if feed.wants_scan:
            shell.subscribe(keys.scan, SCAN, self.on_scan)
        shell.subscribe(keys.goal, GOAL, self._targets.take_target)
        shell.subscribe(keys.pose, ODOMETRY, self._targets.take_odom)
        self._update_state()
        if feed.wants_map:
            shell.fetch(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
        shell.fetch(keys.goal, GOAL, self._targets.take_target)

    def on_scan(self, scan: LaserScan) -> None:
        with self._lock:
            self.planning.on_scan(scan)

    def on_obstacles(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            self.planning.on_map(obstacle_map)
        self._update_state()

    def _update_state(self) -> None:
        feed = self.planning.feed
        if self._unreachable:
            self.shell.set_state("unreachable", self._unreachable)
        elif self._stalled:
            self.shell.set_state("stalled", "local minimum: no progress towards the goal")
        elif self.planning.ready:
            layers = [f"{feed.static.count} obstacles on the map"] if feed.wants_map else []
            self.shell.set_state("running", " + ".join([*layers, *(["the scan"] if feed.wants_scan else [])]))
        else:
            missing = [what for what, ok in (("map", feed.ready), ("goal", self.planner.goal)) if not ok]
            self.shell.set_state("waiting", "waiting for " + " and ".join(missing))

    def _answer(self, odom: Odometry, target: Goal, changed: bool) -> None:
        with self._lock:
            if changed:
                self.planning.on_goal(target)
                self._stalled, self._unreachable = False, ""
            answer = self.planning.on_odom(odom)
            tracks = self.planning.take_tracks()
        if changed:
            self._update_state()
        if answer is None:
            return
        desired, plan = answer
        if tracks is not None and self._tracks is not None:  # before the desired pose: the monitor acts on both
            self._tracks.put(tracks)
        self._desired.put(desired)
        self.shell.note_stamp(odom.stamp)
        if plan is not None and self._route is not None:
            self._route.put(plan)
        if desired.stalled != self._stalled or desired.detail != self._unreachable:
            self._stalled, self._unreachable = desired.stalled, desired.detail if desired.unreachable else ""
            self._update_state()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_member_arguments(parser, PlannerSettings)
    add_fleet_arguments(parser)


def main(args: argparse.Namespace) -> int:
    settings = struct_from_args(PlannerSettings, args, profile=args.profile)
    if names_a_fleet(args):
        return run_fleet_planner(args, settings)

    def build(shell: ServiceShell, setup: ServiceSetup) -> ApfService:
        planner = settings.planner(setup.robot_radius_m, setup.goal_tolerance_m)
        workspace = setup.scenario.workspace if setup.scenario is not None else None
        return ApfService(shell, Planning(planner, obstacles_of(args), workspace, zones=zones_of(setup)))

    return run_service(SERVICE, args, build)


def run_fleet_planner(args: argparse.Namespace, settings: PlannerSettings) -> int:
    """One planner for the robots of a fleet this process serves; each sees every robot's odometry
    (the process's one :class:`~apfnav.common.fleet.FleetTable`) for mutual avoidance."""

    def build(shell: RobotShell, setup: ServiceSetup, dispatch: FleetDispatch) -> ApfService:
        neighbours = dispatch.fleet_table(setup.robot_radius_m).neighbours(shell.name)
        planner = settings.planner(setup.robot_radius_m, setup.goal_tolerance_m)
        workspace = setup.scenario.workspace if setup.scenario is not None else None
        planning = Planning(planner, obstacles_of(args), workspace, neighbours, zones_of(setup))
        return ApfService(shell, planning)

    # Odometry newest-only: a planner behind in real time plans for where the robots are, not were.
    return run_fleet_member(SERVICE, args, build, newest_only=frozenset({"odom"}))
