"""``apfnav composed SCENARIO``: sim, navigator, planner and controller in one process on one Zenoh session.

Like ROS 2's component composition with intra-process messages: the three cores are called in
turn by the lockstep loop of the one graph factory (:func:`~apfnav.services.graph.run_in_process`,
so the results are those of the separate processes, bit for bit), and every message still goes
on the bus: scans, odometry, desired poses, commands, the map (served to late joiners), the
final odometry at rest and the run summary. The Rerun bridge, a bag recorder or a ROS 2 mirror
sees the same keys as from a graph of separate processes (the navigator's targets on ``goal`` as they
change), for one robot or a fleet (each robot
under ``<ns>/<name>/``, ns ``fleet`` by default). The liveliness tokens of ``sim``, ``apf``,
``lyapunov`` and ``navigator`` are declared for every robot, so health checks and watchers find them. Lockstep only.
``apfnav run --composed`` starts it; ``apfnav sweep`` runs many in parallel.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Iterable
from pathlib import Path

from apfnav.common.argtypes import add_time_limit_argument
from apfnav.common.fleet import FleetKeys
from apfnav.common.keys import Keys, NavigateKeys
from apfnav.common.messages import DesiredPose, Goal, Odometry, RunSummary, Twist, write_summary
from apfnav.common.scenario import DEFAULT_SCENARIO, SOLO, Fleet, Scenario, ScenarioError, load_world
from apfnav.common.service import AliveServices, CountingPublisher, ServiceShell, add_scenario_argument
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.fleet import world_namespace
from apfnav.services.graph import GraphSettings, add_settings_arguments, run_in_process, settings_from_args
from apfnav.services.navigator.core import Update

SERVICE = "composed"
MEMBERS = ("sim", "apf", "lyapunov", "navigator")
#: What the loop puts on each robot's keys.
ROBOT_TOPICS = ("odom", "scan", "desired_pose", "cmd_vel", "route", "goal")


class ComposedGraph:
    """The three members on one shell: the loop in process, every robot's messages put on the shell's
    transport under its keys (a world of one: the namespace's own; a fleet's robots: ``<ns>/<name>/…``)."""

    def __init__(self, shell: ServiceShell, world: Scenario | Fleet, settings: GraphSettings) -> None:
        self.shell = shell
        self.world = world
        self.settings = settings
        names = world.names
        self.keys = FleetKeys(shell.keys.namespace, solo=world.solo)
        # Blocking, not dropping: nothing paces this loop but its own compute, so a recorder or a viewer
        # slower than it would lose samples from a full link; waiting for them keeps every step on the bus
        # (without subscribers a put never waits). The separate processes are paced by their round trips.
        publisher = functools.partial(shell.publisher, block_when_congested=True)
        self._out: dict[str, dict[str, CountingPublisher]] = {}
        obstacle_map = world.obstacle_map()
        for name in names:
            keys = self.keys.robot(name)
            self._out[name] = {topic: publisher(getattr(keys, topic)) for topic in ROBOT_TOPICS}
            navigate = NavigateKeys(keys.namespace)
            self._out[name] |= {
                f"navigate/{part}": publisher(getattr(navigate, part)) for part in ("feedback", "result")
            }
            if not self.keys.solo:  # a world of one's summary is its robot's
                self._out[name]["run_summary"] = shell.publisher(keys.run_summary, express=False)
            shell.serve(keys.obstacles, obstacle_map)
        self._summary = shell.publisher(shell.keys.run_summary, express=False)
        self._alive = AliveServices(shell.transport, shell.keys)
        self._targets: dict[str, Goal] = {}

    def wait_for(self, services: Iterable[str], timeout_s: float = 60.0) -> bool:
        """Until every named subscriber is alive (so it sees step 0), False after ``timeout_s`` or a stop."""
        return self._alive.wait_for(services, timeout_s, self.shell.stop_event)

    def _on_step(self, name: str, odom: Odometry, desired: DesiredPose | None, command: Twist, target: Goal) -> None:
        out = self._out[name]
        out["odom"].put(odom)
        if desired is not None:
            out["desired_pose"].put(desired)
        out["cmd_vel"].put(command)
        if target.plain() != self._targets.get(name):
            self._targets[name] = target.plain()
            out["goal"].put(target)

    def _on_navigation(self, name: str, update: Update) -> None:
        if update.feedback is not None:
            self._out[name]["navigate/feedback"].put(update.feedback)
        if update.result is not None:
            self._out[name]["navigate/result"].put(update.result)

    def run(self) -> RunSummary:
        """One episode; then every robot at rest on its ``odom`` and the summaries on ``run/summary``."""
        for name in self.world.names:
            for member in MEMBERS:
                self.shell.transport.declare_token(self.keys.robot(name).alive(member))
        self.shell.set_state("running", "lockstep, composed")
        summary = run_in_process(
            self.world,
            self.settings,
            observer=self._on_step,
            scan_observer=lambda name, scan: self._out[name]["scan"].put(scan),
            route_observer=lambda name, plan: self._out[name]["route"].put(plan),
            navigation_observer=self._on_navigation,
        )
        for name, own in (summary.robots or {SOLO: summary}).items():
            self._out[name]["odom"].put(Odometry(own.sim_time_s, own.final_x, own.final_y, own.final_heading_rad))
            if "run_summary" in self._out[name]:
                self._out[name]["run_summary"].put(own)
        self._summary.put(summary)
        self.shell.set_state("finished", f"outcome {summary.outcome}")
        return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO)
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    parser.add_argument(
        "--wait-for", action="append", default=[], metavar="SERVICE", help="start once this subscriber is alive"
    )
    add_time_limit_argument(parser)
    add_settings_arguments(parser, sim=True)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_world(args.scenario, args.time_limit_s)
        settings = settings_from_args(args, sim=True)
        args.ns = world_namespace(scenario, args.ns)
        options = options_from_args(args, identity=SERVICE)
        keys = Keys(args.ns)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav composed: {exc}", file=sys.stderr)
        return 2
    with ServiceShell.connect(SERVICE, options, keys) as shell:
        shell.install_signal_handlers()
        graph = ComposedGraph(shell, scenario, settings)
        shell.start_status()
        if not graph.wait_for(args.wait_for):
            if shell.stop_event.is_set():  # a signal came while it waited
                return shell.signals.exit_status(1)
            print(f"apfnav composed: {', '.join(args.wait_for)} not alive: not started", file=sys.stderr)
            return 1
        summary = graph.run()
    if args.summary is not None:
        write_summary(args.summary, summary)
    return shell.signals.exit_status(0 if summary.outcome == "reached" else 1)
