"""``apfnav composed SCENARIO``: sim, planner and controller in one process on one Zenoh session.

Like ROS 2's component composition with intra-process messages: the three cores are called in
turn by the lockstep loop of the one graph factory (:func:`~apfnav.services.graph.run_in_process`,
so the results are those of the separate processes, bit for bit), and every message still goes
on the bus: scans, odometry, desired poses, commands, the map (served to late joiners), the
final odometry at rest and the run summary. The Rerun bridge, a bag recorder or a ROS 2 mirror
sees the same keys as from a graph of separate processes. The liveliness tokens of ``sim``,
``apf`` and ``lyapunov`` are declared, so health checks and watchers find them. Lockstep only.
``apfnav run --composed`` starts it; ``apfnav sweep`` runs many in parallel.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Iterable
from pathlib import Path

from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, LaserScan, Odometry, RunSummary, Twist, write_summary
from apfnav.common.scenario import DEFAULT_SCENARIO, Scenario, ScenarioError, load_scenario
from apfnav.common.service import AliveServices, ServiceShell, add_scenario_argument
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.graph import GraphSettings, add_settings_arguments, run_in_process, settings_from_args

SERVICE = "composed"
MEMBERS = ("sim", "apf", "lyapunov")


class ComposedGraph:
    """The three members on one shell: the loop in process, every message put on the shell's transport."""

    def __init__(self, shell: ServiceShell, scenario: Scenario, settings: GraphSettings) -> None:
        self.shell = shell
        self.scenario = scenario
        self.settings = settings
        keys = shell.keys
        # Blocking, not dropping: nothing paces this loop but its own compute, so a recorder or a viewer
        # slower than it would lose samples from a full link; waiting for them keeps every step on the bus
        # (without subscribers a put never waits). The separate processes are paced by their round trips.
        publisher = functools.partial(shell.publisher, block_when_congested=True)
        self._odom = publisher(keys.odom)
        self._scan = publisher(keys.scan)
        self._desired = publisher(keys.desired_pose)
        self._cmd = publisher(keys.cmd_vel)
        self._route = publisher(keys.route)
        self._summary = shell.publisher(keys.run_summary, express=False)
        shell.serve(keys.obstacles, scenario.obstacle_map())
        self._alive = AliveServices(shell.transport, keys)

    def wait_for(self, services: Iterable[str], timeout_s: float = 60.0) -> bool:
        """Until every named subscriber is alive (so it sees step 0), False after ``timeout_s`` or a stop."""
        return self._alive.wait_for(services, timeout_s, self.shell.stop_event)

    def _on_step(self, odom: Odometry, desired: DesiredPose, command: Twist) -> None:
        self._odom.put(odom)
        self._desired.put(desired)
        self._cmd.put(command)

    def _on_scan(self, scan: LaserScan) -> None:
        self._scan.put(scan)

    def run(self) -> RunSummary:
        """One episode; then the robot at rest on ``odom`` and the summary on ``run/summary``."""
        for member in MEMBERS:
            self.shell.transport.declare_token(self.shell.keys.alive(member))
        self.shell.set_state("running", "lockstep, composed")
        summary = run_in_process(
            self.scenario,
            self.settings,
            observer=self._on_step,
            scan_observer=self._on_scan,
            route_observer=self._route.put,
        )
        at_rest = Odometry(summary.sim_time_s, summary.final_x, summary.final_y, summary.final_heading_rad)
        self._odom.put(at_rest)
        self._summary.put(summary)
        self.shell.set_state("finished", f"outcome {summary.outcome}")
        return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO)
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    parser.add_argument(
        "--wait-for", action="append", default=[], metavar="SERVICE", help="start once this subscriber is alive"
    )
    add_settings_arguments(parser, sim=True)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        settings = settings_from_args(args, sim=True)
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
            print(f"apfnav composed: {', '.join(args.wait_for)} not alive: not started", file=sys.stderr)
            return 1
        summary = graph.run()
    if args.summary is not None:
        write_summary(args.summary, summary)
    return 0 if summary.outcome == "reached" else 1
