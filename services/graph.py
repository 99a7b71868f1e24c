"""The one graph factory: sim, planner and controller from a scenario plus typed settings.

Every way apfnav runs its graph builds the members here: the service shells
(from their flags), the in-process loop (:func:`run_in_process`, the lockstep
reference and the benchmark's no-transport floor), the launcher, the bench
and the tests (as processes, :func:`start_router` and :func:`start_graph`).
Settings become flags (``*_argv``) and flags become settings (``*_from_args``)
in this one module, so a lockstep run of the processes equals the in-process
loop by construction, not because two sets of defaults happen to agree.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np

from apfnav.common.argtypes import float_in, positive_float
from apfnav.common.fleet import FleetTable
from apfnav.common.messages import DesiredPose, LaserScan, Odometry, RoutePlan, RunSummary, Twist
from apfnav.common.obstacles import OBSTACLE_SOURCES, ObstacleFeed, ObstacleSource
from apfnav.common.processes import ManagedProcess, ProcessGroup, apfnav_argv, free_loopback_port, wait_for_port
from apfnav.common.scenario import Fleet, Scenario
from apfnav.common.service import add_scenario_arguments
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.apf.core import ApfConfig, ApfPlanner, Planning, smooth_apf_config
from apfnav.services.lyapunov.core import (
    DEFAULT_STOP_DISTANCE_M,
    CollisionMonitor,
    CommandMatcher,
    Controller,
    LyapunovConfig,
    monitor_feed,
    smooth_lyapunov_config,
)
from apfnav.services.sim.core import RunRecorder, SimConfig, WaffleSim, step_episode
from apfnav.services.sim.fleet import FleetSim

StepObserver = Callable[[Odometry, DesiredPose, Twist], None]


#: ``smooth`` (the default): conic pull, repulsion scaled to it, routes and sub-goals, no spinning on the
#: spot; ``paper``: the source paper's field and controller exactly (docs/contract/equations.md, corrected).
Profile = Literal["smooth", "paper"]
PROFILES: tuple[Profile, ...] = ("smooth", "paper")
DEFAULT_PROFILE: Profile = "smooth"


def profile_apf_config(profile: Profile) -> ApfConfig:
    return smooth_apf_config() if profile == "smooth" else ApfConfig()


def profile_lyapunov_config(profile: Profile) -> LyapunovConfig:
    return smooth_lyapunov_config() if profile == "smooth" else LyapunovConfig()


class PlannerSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The APF's profile, switches and main gains (None: the profile's; the rest are its :class:`ApfConfig`)."""

    profile: Profile = DEFAULT_PROFILE
    goal_factor: bool = True
    vortex: bool = True
    stall_detection: bool = True
    k_att: float | None = None
    k_rep: float | None = None
    q_star_m: float | None = None

    def apf_config(self, robot_radius_m: float, goal_tolerance_m: float) -> ApfConfig:
        base = profile_apf_config(self.profile)
        return msgspec.structs.replace(
            base,
            k_att=base.k_att if self.k_att is None else self.k_att,
            k_rep=base.k_rep if self.k_rep is None else self.k_rep,
            q_star_m=base.q_star_m if self.q_star_m is None else self.q_star_m,
            robot_radius_m=robot_radius_m,
            goal_tolerance_m=goal_tolerance_m,
            goal_factor=self.goal_factor,
            vortex_gain=base.vortex_gain if self.vortex else 0.0,
            stall_detection=self.stall_detection,
        )


class ControllerSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The controller's profile, main gains (None: the profile's), collision monitor and whose liveliness it follows."""

    profile: Profile = DEFAULT_PROFILE
    stop_distance_m: float = DEFAULT_STOP_DISTANCE_M
    planner: str = "apf"
    k1: float | None = None
    k2: float | None = None

    def lyapunov_config(self) -> LyapunovConfig:
        base = profile_lyapunov_config(self.profile)
        k1 = base.k1 if self.k1 is None else self.k1
        return msgspec.structs.replace(base, k1=k1, k2=base.k2 if self.k2 is None else self.k2)


def profile_obstacles(profile: Profile) -> ObstacleSource:
    """A profile's obstacle source: the default profile layers the map and the scan; the paper's plans
    from the map, as the source paper did."""
    return "layered" if profile == "smooth" else "map"


class GraphSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything that decides what the graph computes (not how it is transported or paced).

    ``obstacles``: where the planner takes the obstacles from (:mod:`apfnav.common.obstacles`): the map
    (``robot/obstacles``: static circles and walls), the lidar (``robot/scan``: everything, movers too), or
    both layered; None: the planner profile's (:func:`profile_obstacles`). The collision monitor watches
    the scan whatever the source.
    """

    sim: SimConfig = SimConfig()
    planner: PlannerSettings = PlannerSettings()
    controller: ControllerSettings = ControllerSettings()
    obstacles: ObstacleSource | None = None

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


# -- the cores ---------------------------------------------------------------
def build_planner(settings: PlannerSettings, robot_radius_m: float, goal_tolerance_m: float) -> ApfPlanner:
    return ApfPlanner(settings.apf_config(robot_radius_m, goal_tolerance_m))


def build_controller(settings: ControllerSettings, robot_radius_m: float) -> Controller:
    monitor = CollisionMonitor(stop_distance_m=settings.stop_distance_m, robot_radius_m=robot_radius_m)
    return Controller(settings.lyapunov_config(), monitor)


def build_sim(scenario: Scenario, config: SimConfig) -> tuple[WaffleSim, RunRecorder]:
    sim = WaffleSim(scenario, config)
    return sim, RunRecorder(scenario, scenario.goal_tolerance_m, period_s=config.period_s)


@dataclass
class RobotLoop:
    """One robot's planner and controller as the shells run them: the same :class:`Planning` and
    :class:`CommandMatcher` (with its monitor's feed), wired in one process as in a lockstep graph."""

    planning: Planning
    matcher: CommandMatcher
    monitor: ObstacleFeed

    @classmethod
    def of(
        cls, scenario: Scenario, settings: GraphSettings, neighbours: Callable[[Odometry], np.ndarray] | None = None
    ) -> RobotLoop:
        """``neighbours``: a fleet member's view of the others (:meth:`FleetTable.neighbours`)."""
        planner = build_planner(settings.planner, scenario.robot_radius, scenario.goal_tolerance_m)
        controller = build_controller(settings.controller, scenario.robot_radius)
        source = settings.obstacle_source
        planning = Planning(planner, source, scenario.workspace, neighbours)
        loop = cls(planning, CommandMatcher(controller), None)  # type: ignore[arg-type]
        loop.monitor = monitor_feed(controller.monitor, source)
        loop.matcher.planner_alive = True  # the planner is in this process
        goal, obstacle_map = scenario.goal_message(), scenario.obstacle_map()
        loop.planning.on_goal(goal)
        loop.matcher.set_goal(goal)
        loop.planning.on_map(obstacle_map)  # the sim's map, as the shells query it (taken where wanted)
        loop.monitor.on_map(obstacle_map)
        return loop

    @property
    def planner(self) -> ApfPlanner:
        return self.planning.planner

    @property
    def wants_scan(self) -> bool:
        return self.planning.feed.wants_scan or self.monitor.wants_scan

    def answer(self, odom: Odometry, scan: LaserScan | None) -> tuple[DesiredPose, Twist, RoutePlan | None]:
        """Step k's scan (when the lidar fired) and odometry → the desired pose, the command and the
        route when it changed, by the calls the shells make on those messages."""
        if scan is not None:
            self.planning.on_scan(scan)
            self.monitor.on_scan(scan)
        self.monitor.on_odom(odom)
        self.matcher.on_odom(odom)
        answer = self.planning.on_odom(odom)
        if answer is None:
            raise RuntimeError("the planner has its map and goal in process: it answers every odometry")
        desired, plan = answer
        command = self.matcher.on_desired(desired)
        assert command is not None  # its odometry came first
        return desired, command, plan


def run_in_process(
    scenario: Scenario,
    settings: GraphSettings | None = None,
    observer: StepObserver | None = None,
    scan_observer: Callable[[LaserScan], None] | None = None,
    route_observer: Callable[[RoutePlan], None] | None = None,
) -> RunSummary:
    """The whole loop in one process with lockstep semantics and no transport, to the episode's end.

    Step k: (the scan of step k, when the lidar fires) → odometry k → APF desired pose →
    Lyapunov command → the sim applies it for one period, exactly what a lockstep run over
    Zenoh does, in either obstacle mode. ``scan_observer`` sees every scan the lidar takes (in map
    mode too, as the sim service publishes them), before the step's odometry.
    """
    settings = settings or GraphSettings()
    sim, recorder = build_sim(scenario, settings.sim)
    loop = RobotLoop.of(scenario, settings)
    started = time.perf_counter()
    while recorder.outcome is None:
        odom = sim.odometry()
        scan = sim.scan() if loop.wants_scan or scan_observer is not None else None
        if scan is not None and scan_observer is not None:
            scan_observer(scan)
        desired, command, plan = loop.answer(odom, scan)
        if observer is not None:
            observer(odom, desired, command)
        if plan is not None and route_observer is not None:
            route_observer(plan)
        step_episode(sim, recorder, command)
    wall = time.perf_counter() - started
    return recorder.summary(
        sim, wall_time_s=wall, steps_per_s=sim.step_index / wall if wall else 0.0, clock="lockstep", speed=0.0
    )


FleetObserver = Callable[[str, Odometry, DesiredPose, Twist], None]


def build_fleet_sim(fleet: Fleet, config: SimConfig) -> FleetSim:
    return FleetSim(fleet, config)


def run_fleet_in_process(
    fleet: Fleet, settings: GraphSettings | None = None, observer: FleetObserver | None = None
) -> RunSummary:
    """A fleet's whole loop in one process, with the lockstep graph's semantics: at step k every running
    robot answers its odometry k, seeing the others through a :class:`FleetTable` as the planner
    processes do (their odometry of step k − 1, carried forward), then the fleet steps together."""
    settings = settings or GraphSettings()
    sim = build_fleet_sim(fleet, settings.sim)
    table = FleetTable(fleet.robot_radius)
    loops = {name: RobotLoop.of(scenario, settings, table.neighbours(name)) for name, scenario in sim.members.items()}
    started = time.perf_counter()
    while sim.outcome is None:
        odoms = sim.odometry()
        scans = sim.scans()
        for name, odom in odoms.items():
            table.update(name, odom)
        commands: dict[str, Twist | None] = {}
        for name in sim.running:
            odom = odoms[name]
            desired, command, _ = loops[name].answer(odom, scans.get(name))
            if observer is not None:
                observer(name, odom, desired, command)
            commands[name] = command
        sim.step(commands)
    return sim.summary(wall_time_s=time.perf_counter() - started, clock="lockstep", speed=0.0)


# -- settings <-> flags --------------------------------------------------------
def add_obstacle_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--obstacles",
        choices=OBSTACLE_SOURCES,
        help="where the planner takes obstacles from: the map (robot/obstacles), the lidar alone (robot/scan), or "
        "layered, both (default: the profile's, layered for smooth, map for paper)",
    )


def obstacles_of(args: argparse.Namespace) -> ObstacleSource:
    """The obstacle source those flags give (``--obstacles``, else the ``--profile``'s)."""
    return profile_obstacles(args.profile) if args.obstacles is None else args.obstacles


def add_profile_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default=DEFAULT_PROFILE,
        help="smooth (default): conic pull, a margin, routes out of traps; paper: the source paper's field exactly",
    )


def add_settings_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, sim: bool) -> None:
    """The flags of a whole graph's settings (the sim's too with ``sim``): for composed runs and replays."""
    if sim:
        add_sim_arguments(parser)
    add_profile_argument(parser)
    add_planner_arguments(parser)
    add_controller_arguments(parser)
    add_obstacle_arguments(parser)


def settings_from_args(args: argparse.Namespace, *, sim: bool) -> GraphSettings:
    """The :class:`GraphSettings` those flags give (the sim's defaults without ``sim``)."""
    return GraphSettings(
        sim=sim_config_from_args(args) if sim else SimConfig(),
        planner=planner_from_args(args),
        controller=controller_from_args(args),
        obstacles=args.obstacles,
    )


def add_member_arguments(parser: argparse.ArgumentParser, role: str) -> None:
    """A planning/control member's flags: scenario, its own settings, the obstacle source, the connection."""
    add_scenario_arguments(parser)
    add_profile_argument(parser)
    {"apf": add_planner_arguments, "lyapunov": add_controller_arguments}[role](parser)
    add_obstacle_arguments(parser)
    add_connection_args(parser)


def add_planner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-goal-factor", action="store_true", help="turn the Ge-Cui goal-distance factor off")
    parser.add_argument("--no-vortex", action="store_true", help="turn the goal-side vortex off")
    parser.add_argument("--no-stall-detection", action="store_true", help="never report a stall")
    smooth, paper = profile_apf_config("smooth"), profile_apf_config("paper")
    for flag, field, what in (
        ("--k-att", "k_att", "attraction gain"),
        ("--k-rep", "k_rep", "repulsion gain"),
        ("--q-star", "q_star_m", "influence distance of the obstacles, m"),
    ):
        values = f"smooth {getattr(smooth, field):.4g}, paper {getattr(paper, field):.4g}"
        parser.add_argument(flag, type=positive_float, help=f"{what} (default: the profile's, {values})")


def planner_from_args(args: argparse.Namespace) -> PlannerSettings:
    return PlannerSettings(
        profile=args.profile,
        goal_factor=not args.no_goal_factor,
        vortex=not args.no_vortex,
        stall_detection=not args.no_stall_detection,
        k_att=args.k_att,
        k_rep=args.k_rep,
        q_star_m=args.q_star,
    )


def planner_argv(settings: PlannerSettings) -> list[str]:
    flags = {"--no-goal-factor": settings.goal_factor, "--no-vortex": settings.vortex}
    flags["--no-stall-detection"] = settings.stall_detection
    argv = ["--profile", settings.profile, *(flag for flag, on in flags.items() if not on)]
    for flag, field in (("--k-att", "k_att"), ("--k-rep", "k_rep"), ("--q-star", "q_star_m")):
        if getattr(settings, field) is not None:  # only what is set: argv stays short
            argv += [flag, repr(getattr(settings, field))]
    return argv


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stop-distance",
        type=float_in(0.0, 10.0),
        default=DEFAULT_STOP_DISTANCE_M,
        metavar="M",
        help="collision monitor: refuse to drive towards anything closer than this (default 0.05)",
    )
    parser.add_argument("--planner", default="apf", help="service whose liveliness the controller follows")
    gains = LyapunovConfig()
    for flag, value, what in (("--k1", gains.k1, "distance gain k1"), ("--k2", gains.k2, "heading gain k2")):
        parser.add_argument(flag, type=positive_float, help=f"{what} (default {value} in both profiles)")


def controller_from_args(args: argparse.Namespace) -> ControllerSettings:
    return ControllerSettings(
        profile=args.profile, stop_distance_m=args.stop_distance, planner=args.planner, k1=args.k1, k2=args.k2
    )


def controller_argv(settings: ControllerSettings) -> list[str]:
    argv = [
        "--profile",
        settings.profile,
        "--stop-distance",
        repr(settings.stop_distance_m),
        "--planner",
        settings.planner,
    ]
    for flag, field in (("--k1", "k1"), ("--k2", "k2")):
        if getattr(settings, field) is not None:  # only what is set: argv stays short
            argv += [flag, repr(getattr(settings, field))]
    return argv


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate-hz", type=positive_float, default=50.0, help="odometry/step rate (default 50)")
    parser.add_argument(
        "--cmd-timeout-s",
        type=positive_float,
        default=0.5,
        help="sim seconds without cmd_vel before the robot stops (default 0.5)",
    )
    parser.add_argument("--no-accel-limit", action="store_true", help="remove the 1.0 m/s² linear limit")
    parser.add_argument(
        "--angular-accel-limit",
        type=positive_float,
        metavar="RAD_S2",
        help="angular acceleration limit (default: none)",
    )


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    return SimConfig(
        rate_hz=args.rate_hz,
        cmd_timeout_s=args.cmd_timeout_s,
        linear_accel_max_mps2=None if args.no_accel_limit else 1.0,
        angular_accel_max_rad_s2=args.angular_accel_limit,
    )


def sim_argv(config: SimConfig) -> list[str]:
    argv = ["--rate-hz", repr(config.rate_hz), "--cmd-timeout-s", repr(config.cmd_timeout_s)]
    if config.linear_accel_max_mps2 is None:
        argv.append("--no-accel-limit")
    elif config.linear_accel_max_mps2 != 1.0:
        raise ValueError("the sim's flags give the linear acceleration limit as 1.0 m/s² or none")
    if config.angular_accel_max_rad_s2 is not None:
        argv += ["--angular-accel-limit", repr(config.angular_accel_max_rad_s2)]
    return argv


# -- processes -----------------------------------------------------------------
@dataclass(frozen=True)
class Router:
    """A router process on a loopback port: where to connect, and how to start it again."""

    endpoint: str
    port: int
    argv: tuple[str, ...]

    def start(self, group: ProcessGroup, timeout_s: float = 15.0) -> ManagedProcess:
        process = group.start("router", self.argv)
        if not wait_for_port("127.0.0.1", self.port, timeout_s):
            raise RuntimeError(f"the router did not start listening on {self.endpoint}")
        return process


def start_router(group: ProcessGroup, secure_dir: str | None = None) -> Router:
    """Start ``apfnav router`` on a free loopback port (TLS with ``secure_dir``) and wait until it listens."""
    port = free_loopback_port()
    endpoint = f"{'tls' if secure_dir else 'tcp'}/127.0.0.1:{port}"
    secure = ["--secure", str(secure_dir)] if secure_dir else []
    router = Router(endpoint, port, tuple(apfnav_argv("router", "--listen", endpoint, *secure)))
    router.start(group)
    return router


def member_argv(name: str, scenario: str, connection: Sequence[str], settings: GraphSettings, *extra: str) -> list[str]:
    """argv of one graph member (``sim``, ``apf``, ``lyapunov``) for ``settings``, plus ``extra`` flags."""
    if name == "sim":
        return apfnav_argv("sim", scenario, *sim_argv(settings.sim), *extra, *connection)
    if name == "composed":  # all three in one process (services/composed.py), one profile for both
        if settings.planner.profile != settings.controller.profile:
            raise ValueError("a composed graph runs one profile: the planner's and the controller's differ")
        own = [*sim_argv(settings.sim), *planner_argv(settings.planner), *controller_argv(settings.controller)[2:]]
        source = settings.obstacle_source
        return apfnav_argv("composed", scenario, *own, "--obstacles", source, *extra, *connection)
    own = {"apf": planner_argv(settings.planner), "lyapunov": controller_argv(settings.controller)}
    own = {name: [*flags, "--obstacles", settings.obstacle_source] for name, flags in own.items()}
    if name not in own:
        raise ValueError(f"{name!r} is not a graph member (sim, apf, lyapunov, composed)")
    return apfnav_argv(name, "--scenario", scenario, *own[name], *extra, *connection)


def start_graph(
    group: ProcessGroup,
    scenario: str,
    connection: Sequence[str],
    settings: GraphSettings | None = None,
    *,
    sim_args: Sequence[str] = (),
    members: Sequence[str] = ("apf", "lyapunov", "sim"),
) -> dict[str, ManagedProcess]:
    """Start the members (planner and controller before the sim, which primes the graph) as processes."""
    settings = settings or GraphSettings()
    return {
        name: group.start(name, member_argv(name, scenario, connection, settings, *(sim_args if name == "sim" else ())))
        for name in members
    }
