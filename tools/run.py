"""``apfnav run``: one scenario end to end, each service its own OS process.

Starts a router on a free loopback port unless one is named (``--connect``,
repeatable, or ``$APFNAV_ROUTER``), then the graph from the one graph factory
(:func:`apfnav.services.graph.start_graph`); shows progress (sim time, distance
to the goal, speed) on stderr; when the sim ends the episode it reads the run
summary the sim wrote, stops every child by PID and writes/prints the summary.
A child that dies early, a wall-clock timeout or Ctrl-C ends the run with
outcome ``error``. Exit status: 0 reached, 1 any other outcome, 2 bad input, 128 + N after signal N
(130: Ctrl-C) cut the run short (a signal after the sim ended the episode, such as the Ctrl-C that
ends ``--serve``, does not).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec

from apfnav.common.argtypes import add_clock_arguments, add_time_limit_argument, positive_float, renamed
from apfnav.common.codec import NAVIGATION_FEEDBACK, ODOMETRY, InvalidMessageError
from apfnav.common.fleet import FleetKeys
from apfnav.common.keys import Keys, NavigateKeys
from apfnav.common.messages import (
    NavigationFeedback,
    Odometry,
    RunSummary,
    summary_from_json,
    summary_to_json,
    write_summary,
)
from apfnav.common.processes import ManagedProcess, ProcessGroup, apfnav_argv
from apfnav.common.scenario import DEFAULT_SCENARIO, SOLO, Fleet, Scenario, ScenarioError, load_world
from apfnav.common.service import LOG_LEVEL_ENV, AliveServices, add_scenario_argument
from apfnav.common.signals import StopSignals
from apfnav.common.transport import ZenohTransport
from apfnav.common.zenoh_session import (
    ConfigError,
    ConnectionOptions,
    add_connection_args,
    connection_argv,
    given_router_endpoints,
    open_session,
    options_from_args,
)
from apfnav.services.fleet import world_namespace
from apfnav.services.graph import add_settings_arguments, settings_from_args
from apfnav.services.sim.world import WorldSim
from apfnav.tools.goal import progress_line
from apfnav.tools.launch import Router, member_argv, start_graph, start_router

EXIT_REACHED, EXIT_OTHER, EXIT_BAD_INPUT = 0, 1, 2


class _NoRemedies(argparse.Action):
    """The former ``--no-remedies``: both of the planner's remedies off, with a note."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001
        print(f"{parser.prog}: --no-remedies is now --no-goal-factor --no-vortex", file=sys.stderr)
        namespace.goal_factor = namespace.vortex = False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO)
    add_clock_arguments(parser)
    add_time_limit_argument(parser)
    parser.add_argument(
        "--composed", action="store_true", help="sim, planner and controller in one process (lockstep; bus unchanged)"
    )
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    parser.add_argument("--json", action="store_true", help="print the summary JSON on stdout (nothing else there)")
    parser.add_argument(
        "--timeout-s",
        type=positive_float,
        metavar="S",
        help="give up after this many wall seconds (default: the time limit over the speed, lockstep as 1, + 60)",
    )
    renamed(parser, "--wall-timeout-s", "--timeout-s")
    add_settings_arguments(parser.add_argument_group("graph settings (as sim, apf and lyapunov take them)"), sim=True)
    parser.add_argument("--no-remedies", action=_NoRemedies, nargs=0, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    parser.add_argument("--record", type=Path, metavar="FILE.rrd", help="record the run to a Rerun file")
    parser.add_argument("--bag", type=Path, metavar="FILE.mcap", help="record the bus to an MCAP bag, from step 0")
    parser.add_argument("--view", action="store_true", help="watch it in Rerun's native viewer (needs a display)")
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve Rerun's web viewer on 127.0.0.1 (prints its URL; Ctrl-C ends it after the run)",
    )
    parser.add_argument(
        "--wait-for",
        action="append",
        default=[],
        metavar="SERVICE",
        help="start the clock only once this service is alive, so it sees every step (repeatable; e.g. ros2_bridge)",
    )
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    parser.add_argument("--verbose", "-v", action="store_true", help="services log at INFO")
    # --connect names a running router (repeatable; default $APFNAV_ROUTER); without one, run starts its own.
    add_connection_args(parser)


class LatestOdometry:
    """The newest valid odometry of one robot, polled (not a callback per 50 Hz sample: on 2 cores
    every process woken per step slows the loop; the bench measures it)."""

    def __init__(self, transport: ZenohTransport, keys: Keys) -> None:
        self._poll = transport.subscribe_latest(keys.odom)
        self._latest: Odometry | None = None

    def get(self) -> Odometry | None:
        payload = self._poll()
        if payload is not None:
            try:
                self._latest = ODOMETRY.decode(payload)
            except InvalidMessageError:
                pass  # the services count bad input; the progress line only needs good odometry
        return self._latest


class Observer:
    """The launcher's own session: the latest odometry of each robot (for the progress line) and who is alive."""

    def __init__(self, transport: ZenohTransport, keys: Keys, scenario: Scenario | Fleet) -> None:
        self.transport = transport
        self.alive = AliveServices(transport, keys)
        self.scenario = scenario
        self.solo = scenario.solo
        robots = FleetKeys(keys.namespace, solo=self.solo)
        self.robots = {name: LatestOdometry(transport, robots.robot(name)) for name in scenario.names}
        self._members = scenario.members()  # each robot's goal and tolerance, for the progress line
        # A robot's navigator feedback (5 Hz): the distance left along the route, the waypoint.
        self._feedback = transport.subscribe_latest(NavigateKeys(keys.namespace).feedback) if self.solo else None

    @property
    def latest(self) -> Odometry | None:
        """The newest valid odometry seen of a one-robot run (polled now)."""
        return self.robots[SOLO].get() if self.solo else None

    def progress_line(self) -> str | None:
        scenario = self.scenario
        if not self.solo:
            return self._fleet_line(scenario)  # type: ignore[arg-type]
        odom = self.latest
        if odom is None:
            return None
        speeds = f"v={odom.v:+.3f} m/s  omega={odom.omega:+.2f} rad/s"
        feedback = self._latest_feedback()
        if feedback is not None:
            return f"t={odom.stamp:7.2f}s  {progress_line(feedback).strip()}  {speeds}"
        distance = math.hypot(odom.x - scenario.goal.x, odom.y - scenario.goal.y)
        return f"t={odom.stamp:7.2f}s  distance to goal {distance:6.3f} m  {speeds}"

    def _latest_feedback(self) -> NavigationFeedback | None:
        payload = self._feedback() if self._feedback is not None else None
        if payload is not None:
            try:
                self._last_feedback = NAVIGATION_FEEDBACK.decode(payload)
            except InvalidMessageError:
                pass
        return getattr(self, "_last_feedback", None)

    def _fleet_line(self, fleet: Fleet) -> str | None:
        """Robots within their goal tolerance of all, and the one farthest from its goal."""
        members = self._members
        seen = {name: odom for name, latest in self.robots.items() if (odom := latest.get()) is not None}
        if not seen:
            return None
        distance = {n: math.hypot(o.x - members[n].goal.x, o.y - members[n].goal.y) for n, o in seen.items()}
        arrived = sum(distance[n] <= members[n].goal_tolerance_m for n in distance)
        worst = max(distance, key=distance.__getitem__)
        stamp = max(o.stamp for o in seen.values())
        return (
            f"t={stamp:7.2f}s  robots at their goals {arrived}/{len(fleet.robots)}  "
            f"farthest {worst} {distance[worst]:6.3f} m from its goal"
        )


def error_summary(
    world: Scenario | Fleet, detail: str, wall_s: float, last: Odometry | None, clock: str = "realtime"
) -> RunSummary:
    """The summary of a run that ended without the sim's, by the world's own summary builder: every run
    ended in an error where it started, or a lone robot where its last odometry seen put it."""
    sim = WorldSim(world)
    if last is not None and sim.solo:
        robot = sim.robots[SOLO]
        robot.state.x, robot.state.y, robot.state.theta = last.x, last.y, last.theta
        robot.step_index = sim.step_index = round(last.stamp / sim.config.period_s)
    sim.end_all("error", detail)
    return sim.summary(wall_time_s=wall_s, clock=clock, speed=0.0 if clock == "lockstep" else 1.0)


def _metres(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f} m"


def _seconds(value: float | None, absent: str) -> str:
    """Sim seconds, or ``absent``."""
    return absent if value is None else f"{value} s"


def format_summary(summary: RunSummary) -> str:
    """The summary for a person: a line per figure, none saying ``None`` (a figure the run has not got is
    left out or said in words)."""
    lat = summary.loop_latency_us
    lines = [
        f"scenario         {summary.scenario}",
        f"outcome          {summary.outcome}" + (f"  ({summary.detail})" if summary.detail else ""),
        f"time to goal     {_seconds(summary.time_to_goal_s, 'not reached')}",
        f"sim time         {summary.sim_time_s} s",
        f"path length      {summary.path_length_m:.3f} m",
        f"min clearance    {_metres(summary.min_clearance_m)}",
        f"final error      {_metres(summary.final_position_error_m)}",
        f"collisions       {summary.collisions}   stalls {summary.stalls}",
        f"steps/s          {summary.steps_per_s}   wall {summary.wall_time_s} s",
    ]
    if lat is not None:  # a loop in one process (composed) has no bus round trip to measure
        lines.append(f"loop latency     p50 {lat.p50} us  p99 {lat.p99} us")
    return "\n".join([*lines, *_fleet_lines(summary)])


def _fleet_lines(summary: RunSummary) -> list[str]:
    """A fleet summary's own part: robot-to-robot contacts, then one line per robot."""
    if summary.robots is None:
        return []
    lines = [f"robot contacts   {summary.robot_collisions}   robots {len(summary.robots)}"]
    for name, robot in summary.robots.items():
        when, clearance = _seconds(robot.time_to_goal_s, "—"), _metres(robot.min_clearance_m)
        lines.append(f"  {name:<14} {robot.outcome:<11} at {when}  min clearance {clearance}")
    return lines


class Launch:
    """One ``apfnav run``: the processes, the observer session, and how the run ended."""

    def __init__(self, args: argparse.Namespace, scenario: Scenario | Fleet, options: ConnectionOptions) -> None:
        self.args = args
        self.scenario = scenario
        self.options = options
        self.keys = Keys(options.namespace)
        self.stop = threading.Event()
        self.stop_reason = ""
        #: The sim ended the episode by itself: a signal from now on (while the bridge and the recorder
        #: flush, or ending --serve) does not cut the run short.
        self.run_over = False
        self.started = time.perf_counter()
        self.watching = bool(args.record or args.view or args.serve)
        env = dict(os.environ)
        env.setdefault(LOG_LEVEL_ENV, "INFO" if args.verbose else "WARNING")
        self.group = ProcessGroup(env=env)
        self.router: Router | None = None
        self.observer: Observer | None = None

    def on_signal(self, signum: int) -> None:
        if not self.run_over:
            self.stop_reason = f"stopped by signal {signum}"
        self.stop.set()

    def connect(self) -> None:
        """Start a router unless one was named (not waiting for it to listen: see :meth:`observe`)."""
        if not given_router_endpoints(self.args):
            self.router = start_router(
                self.group, str(self.options.secure_dir) if self.options.secure_dir else None, wait=False
            )
            self.options = dataclasses.replace(self.options, connect=(self.router.endpoint,))

    def observe(self) -> None:
        """Wait for our router to listen, then open the observer session on it."""
        if self.router is not None:
            self.router.wait_listening()
        try:
            self.observer = Observer(ZenohTransport(open_session(self.options)), self.keys, self.scenario)
        except ConfigError as exc:
            print(f"apfnav run: progress display off: {exc}", file=sys.stderr)

    def start(self, summary_path: Path) -> ManagedProcess:
        """The bridge first when watching (it must see the first step), then the graph; the sim process."""
        args, scenario = self.args, str(self.args.scenario)
        connection = connection_argv(self.options)
        # The sim's first odometry waits for these subscribers (--wait-for), so they see step 0 on.
        wait_for = [flag for service in args.wait_for for flag in ("--wait-for", service)]
        if self.watching:
            sinks = [*(["--save", str(args.record)] if args.record else []), *(["--spawn"] if args.view else [])]
            sinks += ["--serve"] if args.serve else []
            profile = ["--profile", args.profile]  # for the report's titles
            self.group.start("bridge", apfnav_argv("bridge", scenario, *sinks, *profile, *connection))
            wait_for += self._wait_alive("rerun_bridge", "the Rerun bridge")  # record from the very first step
        if args.bag:
            self.group.start("recorder", apfnav_argv("record", str(args.bag), scenario, *connection))
            wait_for += self._wait_alive("recorder", "the bag recorder")
        settings = settings_from_args(args, sim=True)
        limit = ["--time-limit-s", repr(args.time_limit_s)] if args.time_limit_s is not None else []
        if args.composed:  # one process; the launcher watches it under the sim's name
            extra = [*wait_for, *limit, "--summary", str(summary_path)]
            return self.group.start("sim", member_argv("composed", scenario, connection, settings, *extra))
        clock = ["--lockstep"] if args.lockstep else ["--speed", str(args.speed)]
        sim_args = [*clock, *limit, *wait_for, "--summary", str(summary_path)]
        return start_graph(self.group, scenario, connection, settings, sim_args=sim_args)["sim"]

    def _wait_alive(self, service: str, what: str) -> list[str]:
        """Wait for a subscriber that must see every step; the sim's flags that make it wait for it too."""
        if self.observer is None or not self.observer.alive.wait_for([service], 60.0, self.stop):
            raise RuntimeError(f"{what} did not come up")
        return ["--wait-for", service]

    def monitor(self, sim: ManagedProcess) -> None:
        """Until the sim exits, another child dies, the wall timeout passes or a signal comes; progress lines."""
        args = self.args
        # Lockstep waits for every answer, so on a loaded machine it may run slower than real time: it gets
        # the scenario's time limit in wall seconds (plus the minute every run gets).
        speed = 1.0 if args.lockstep else args.speed
        wall_timeout = args.timeout_s or self.scenario.time_limit_s / speed + 60.0
        next_line = time.monotonic() + 1.0
        while not self.stop.is_set() and sim.exited() is None:
            dead = self.group.first_exited(exclude=("sim",))
            if dead is not None:
                self.stop_reason = f"{dead.name} exited early with status {dead.exited()}"
                return
            if time.perf_counter() - self.started > wall_timeout:
                self.stop_reason = f"no result within {wall_timeout:.0f} wall seconds"
                return
            if not args.quiet and self.observer is not None and time.monotonic() >= next_line:
                line = self.observer.progress_line()
                if line:
                    print(line, file=sys.stderr, flush=True)
                next_line += 1.0
            self.stop.wait(0.05)
        self.run_over = not self.stop.is_set() and sim.exited() is not None

    def close_bridge(self) -> None:
        """Let the last messages reach the bridge and the recorder, keep serving when asked, then let them flush."""
        if not (self.watching or self.args.bag):
            return
        self.stop.wait(1.0)
        if self.args.bag:
            self.group.get("recorder").stop(timeout_s=60.0)  # it finishes the bag on SIGTERM
        if not self.watching:
            return
        if self.args.serve and not self.stop.is_set():
            print("apfnav run: run over; the web viewer keeps serving until Ctrl-C", file=sys.stderr, flush=True)
            while not self.stop.is_set() and self.group.get("bridge").exited() is None:
                self.stop.wait(0.2)
        self.group.get("bridge").stop(timeout_s=60.0)  # it flushes the recording on SIGTERM

    def result(self, summary_path: Path) -> RunSummary:
        """The sim's summary (its detail replaced by why the run was cut short, if it was), or an error summary."""
        summary = None
        if summary_path.exists():
            try:
                summary = summary_from_json(summary_path.read_bytes())
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                self.stop_reason = self.stop_reason or f"unreadable summary from the sim: {exc}"
        if summary is not None and not (summary.outcome == "error" and self.stop_reason):
            return summary
        if summary is not None:
            return msgspec.structs.replace(summary, detail=self.stop_reason)
        last = self.observer.latest if self.observer else None
        wall = time.perf_counter() - self.started
        detail = self.stop_reason or "the sim ended without a summary"
        return error_summary(self.scenario, detail, wall, last, "lockstep" if self.args.lockstep else "realtime")

    def run(self) -> RunSummary:
        with tempfile.TemporaryDirectory(prefix="apfnav-run-") as tmp, self.group:
            summary_path = Path(tmp) / "summary.json"
            try:
                self.connect()
                if self.watching or self.args.bag:  # the bridge and the recorder are waited for on the bus
                    self.observe()
                    sim = self.start(summary_path)
                else:  # the graph's imports overlap the router's start-up and the observer's session
                    sim = self.start(summary_path)
                    self.observe()
                self.monitor(sim)
            except RuntimeError as exc:
                self.stop_reason = str(exc)
            else:
                self.close_bridge()
            if self.observer is not None:
                self.observer.transport.close()
            self.group.stop_all()
            return self.result(summary_path)


def missing_extra(args: argparse.Namespace) -> None:
    """ValueError naming the extra a flag needs when it is not installed (checked before anything starts)."""
    if (args.record or args.view or args.serve) and importlib.util.find_spec("rerun") is None:
        raise ValueError("--record/--view/--serve need the viewer extra: pip install 'apfnav[viewer]'")
    if args.bag and importlib.util.find_spec("mcap") is None:
        raise ValueError("--bag needs the bag extra: pip install 'apfnav[bag]'")


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_world(args.scenario, args.time_limit_s)
        args.ns = world_namespace(scenario, args.ns)  # a fleet's robots under <ns>/<name>/, "fleet" by default
        options = options_from_args(args)
        if options.mode == "router":
            raise ValueError("--mode router: the services are peers or clients of a router, not routers")
        missing_extra(args)
        if args.composed and not args.lockstep:
            raise ValueError("--composed runs in lockstep: add --lockstep")
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav run: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    launch = Launch(args, scenario, options)
    signals = StopSignals(on_signal=launch.on_signal).install()
    summary = launch.run()
    if args.summary is not None:
        write_summary(args.summary, summary)
    print(summary_to_json(summary) if args.json else format_summary(summary), flush=True)
    status = EXIT_REACHED if summary.outcome == "reached" else EXIT_OTHER
    return status if launch.run_over else signals.exit_status(status)
