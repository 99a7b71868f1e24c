"""The one graph factory: sim, planner and controller from a scenario plus typed settings, wired.

Each member's settings live beside its core (``PlannerSettings`` in :mod:`apfnav.services.apf.core`,
``ControllerSettings`` in :mod:`apfnav.services.lyapunov.core`, ``SimConfig`` in
:mod:`apfnav.services.sim.core`), their flags are generated from them (:mod:`apfnav.common.settings`),
and processes are launched by :mod:`apfnav.tools.launch`. This module only wires: the graph's settings
(:class:`GraphSettings`), and the in-process loop (:func:`run_in_process`, the lockstep reference and the
benchmark's no-transport floor), which calls the very objects the shells call (:class:`RobotLoop`).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from apfnav.common.fleet import FleetTable, Neighbours
from apfnav.common.localize import LocalizedOdometry
from apfnav.common.messages import DesiredPose, Goal, LaserScan, Odometry, RoutePlan, RunSummary, Twist
from apfnav.common.obstacles import ObstacleFeed, ObstacleSource
from apfnav.common.scenario import Fleet, Scenario
from apfnav.common.settings import (
    Profile,
    add_obstacle_arguments,
    add_profile_argument,
    add_struct_arguments,
    profile_obstacles,
    struct_from_args,
)
from apfnav.common.zones import Zones
from apfnav.services.apf.core import ApfPlanner, PlannerSettings, Planning
from apfnav.services.lyapunov.core import CommandMatcher, ControllerSettings, monitor_feed
from apfnav.services.navigator.core import GoalCheck, Navigator, Update
from apfnav.services.sim.core import SimConfig
from apfnav.services.sim.world import WorldSim

#: Sees each robot's step: its name, odometry, desired pose (None while no goal is driven), command and
#: the navigator's target decided at it.
StepObserver = Callable[[str, Odometry, DesiredPose | None, Twist, Goal], None]


class GraphSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything that decides what the graph computes (not how it is transported or paced).

    ``obstacles``: where the planner takes the obstacles from (:mod:`apfnav.common.obstacles`): the map
    (``robot/obstacles``: static circles and walls), the lidar (``robot/scan``: everything, movers too), or
    both layered; None: the planner profile's (:func:`profile_obstacles`). The collision monitor watches
    the scan whatever the source. ``localize``: the planner, controller and navigator take the robot's
    pose on the map from ``apfnav localize`` ((Z1)/(Z2), ``robot/map_pose``) instead of its odometry.
    """

    sim: SimConfig = SimConfig()
    planner: PlannerSettings = PlannerSettings()
    controller: ControllerSettings = ControllerSettings()
    obstacles: ObstacleSource | None = None
    localize: bool = False

    @property
    def obstacle_source(self) -> ObstacleSource:
        return profile_obstacles(self.planner.profile) if self.obstacles is None else self.obstacles

    @classmethod
    def of_profile(cls, profile: Profile, obstacles: ObstacleSource | None = None) -> GraphSettings:
        """Planner and controller of one profile."""
        return cls(
            planner=PlannerSettings(profile=profile),
            controller=ControllerSettings(profile=profile),
            obstacles=obstacles,
        )

    @classmethod
    def without_remedies(cls, obstacles: ObstacleSource | None = None, profile: Profile = "paper") -> GraphSettings:
        """The plain Khatib field (no Ge–Cui factor, no vortex), by default the paper's."""
        planner = PlannerSettings(profile=profile, goal_factor=False, vortex=False)
        return cls(planner=planner, controller=ControllerSettings(profile=profile), obstacles=obstacles)

    @property
    def profile(self) -> Profile:
        """The planner's profile (the controller's is the same unless set apart)."""
        return self.planner.profile


@dataclass
class RobotLoop:
    """One robot's navigator, planner and controller as the shells run them: the same :class:`Navigator`,
    :class:`Planning` and :class:`CommandMatcher` (with its monitor's feed), wired in one process as in
    a lockstep graph (docs/contract/navigation.md, "Lockstep"): odometry k is answered under the target
    the navigator decided at step k − 1, then the navigator takes odometry k and command k."""

    planning: Planning
    matcher: CommandMatcher
    monitor: ObstacleFeed
    navigator: Navigator
    target: Goal
    #: With ``localize``: odometry → the pose on the map, as ``apfnav localize`` gives it (None: odometry).
    localized: LocalizedOdometry | None = None
    #: Sees the navigator's feedback and results as they come (the composed graph puts them on the bus).
    on_news: Callable[[Update], None] | None = None

    @classmethod
    def of(
        cls,
        scenario: Scenario,
        settings: GraphSettings,
        neighbours: Neighbours | None = None,
        robot: str = "",
    ) -> RobotLoop:
        """``neighbours``: a fleet member's view of the others (:meth:`FleetTable.neighbours`); ``robot``:
        its name (the scenario's goal id is derived from it)."""
        planner = settings.planner.planner(scenario.robot_radius, scenario.goal_tolerance_m)
        zones = Zones.of(scenario)
        controller = settings.controller.controller(scenario.robot_radius, zones, neighbours)
        source = settings.obstacle_source
        planning = Planning(planner, source, scenario.workspace, neighbours, zones)
        obstacle_map = scenario.obstacle_map()
        navigator = Navigator(GoalCheck.of_scenario(scenario))
        navigator.start(scenario.navigation_goal(robot))
        loop = cls(
            planning, CommandMatcher(controller), monitor_feed(controller.monitor, source), navigator, navigator.target
        )
        loop.matcher.planner_alive = True  # the planner is in this process
        loop._apply(loop.target)
        loop.planning.on_map(obstacle_map)  # the sim's map, as the shells query it (taken where wanted)
        loop.monitor.on_map(obstacle_map)
        if settings.localize:
            loop.localized = LocalizedOdometry()
            loop.localized.on_map(obstacle_map)
        return loop

    @property
    def planner(self) -> ApfPlanner:
        return self.planning.planner

    @property
    def wants_scan(self) -> bool:
        return self.planning.feed.wants_scan or self.monitor.wants_scan

    def _apply(self, target: Goal) -> None:
        self.planning.on_goal(target)
        self.matcher.set_goal(target)

    def answer(self, odom: Odometry, scan: LaserScan | None) -> tuple[DesiredPose | None, Twist, RoutePlan | None]:
        """Step k's scan (when the lidar fired) and odometry → the desired pose (None while no goal is
        driven), the command and the route when it changed, by the calls the shells make on those
        messages; then the navigator's target for the next step (:attr:`target`). With :attr:`localized`,
        ``odom`` is first turned into the pose on the map, which everything else takes."""
        if self.localized is not None:
            if scan is not None:
                self.localized.on_scan(scan)
            odom = self.localized.on_odom(odom)
        if scan is not None:
            self.planning.on_scan(scan)
            self.monitor.on_scan(scan)
        self.monitor.on_odom(odom)
        command = self.matcher.on_odom(odom)
        desired, plan = None, None
        if command is None:
            answer = self.planning.on_odom(odom)
            if answer is None:
                raise RuntimeError("the planner has its map and goal in process: it answers every odometry")
            desired, plan = answer
            tracks = self.planning.take_tracks()
            if tracks is not None:
                self.matcher.on_tracks(tracks)
            command = self.matcher.on_desired(desired)
            assert command is not None  # its odometry came first
        self.navigate(odom, command, plan)
        return desired, command, plan

    def navigate(self, odom: Odometry, command: Twist, plan: RoutePlan | None) -> None:
        """The navigator takes step k (the route, the odometry, the command); a new target is applied
        from the next step on."""
        nav = self.navigator
        if plan is not None:
            nav.on_route(plan)
        updates = (nav.on_odom(odom), nav.on_command(command))
        if self.on_news is not None:
            for update in updates:
                if update.feedback is not None or update.result is not None:
                    self.on_news(update)
        if any(update.target_changed for update in updates):
            self.target = nav.target
            self._apply(self.target)


def run_in_process(
    world: Scenario | Fleet,
    settings: GraphSettings | None = None,
    observer: StepObserver | None = None,
    scan_observer: Callable[[str, LaserScan], None] | None = None,
    route_observer: Callable[[str, RoutePlan], None] | None = None,
    navigation_observer: Callable[[str, Update], None] | None = None,
    prepare: Callable[[str, RobotLoop], None] | None = None,
) -> RunSummary:
    """A world's whole loop in one process, with the lockstep graph's semantics and no transport.

    Step k: each running robot's scan (when its lidar fires) and odometry k → its planner's desired
    pose → its controller's command, by the shells' own objects (:class:`RobotLoop`); a fleet's robots
    see the others through a :class:`FleetTable` as the planner processes do (their odometry of step
    k − 1, carried forward); then the world steps together. The observers see every robot's messages
    by name (a one-robot scenario's robot is unnamed, ``""``), scans before the step's odometry, and
    ``navigation_observer`` each navigator's feedback and results. ``prepare`` may change each robot's loop
    before the first step (the bench tells planners the truth this way).
    """
    settings = settings or GraphSettings()
    sim = WorldSim(world, settings.sim)
    table = None if sim.solo else FleetTable(world.robot_radius)
    loops = {
        name: RobotLoop.of(member, settings, None if table is None else table.neighbours(name), name)
        for name, member in sim.members.items()
    }
    if prepare is not None:
        for name, loop in loops.items():
            prepare(name, loop)
    if navigation_observer is not None:
        for name, loop in loops.items():
            loop.on_news = lambda update, n=name: navigation_observer(n, update)  # type: ignore[misc]
    started = time.perf_counter()
    while sim.outcome is None:
        odoms = sim.odometry()
        scans = sim.scans()
        if table is not None:
            for name, odom in odoms.items():
                table.update(name, odom)
        commands: dict[str, Twist | None] = {}
        for name in sim.running:
            odom, scan = odoms[name], scans.get(name)
            if scan is not None and scan_observer is not None:
                scan_observer(name, scan)
            loop = loops[name]
            desired, command, plan = loop.answer(odom, scan)
            if loop.localized is not None:  # its pose on the map, as the sim measures it from map_pose
                sim.robots[name].pose_errors.note_map_pose(loop.localized.on_odom(odom))
            if observer is not None:
                observer(name, odom, desired, command, loops[name].target)
            if plan is not None and route_observer is not None:
                route_observer(name, plan)
            commands[name] = command
        sim.step(commands, {name: loops[name].target for name in commands})
    return sim.summary(wall_time_s=time.perf_counter() - started, clock="lockstep", speed=0.0)


# -- a whole graph's flags (composed runs, replays) -----------------------------------------
def add_settings_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, sim: bool) -> None:
    """The flags of a whole graph's settings (the sim's too with ``sim``), each generated from its Struct."""
    if sim:
        add_struct_arguments(parser, SimConfig)
    add_profile_argument(parser)
    add_struct_arguments(parser, PlannerSettings, skip=("profile",))
    add_struct_arguments(parser, ControllerSettings, skip=("profile",))
    add_obstacle_arguments(parser)
    parser.add_argument(
        "--localize",
        action="store_true",
        help="match the scans to the map (apfnav localize): plan and drive on the pose on the map, not odometry",
    )


def settings_from_args(args: argparse.Namespace, *, sim: bool) -> GraphSettings:
    """The :class:`GraphSettings` those flags give (the sim's defaults without ``sim``)."""
    return GraphSettings(
        sim=struct_from_args(SimConfig, args) if sim else SimConfig(),
        planner=struct_from_args(PlannerSettings, args, profile=args.profile),
        controller=struct_from_args(ControllerSettings, args, profile=args.profile),
        obstacles=args.obstacles,
        localize=getattr(args, "localize", False),
    )
