"""``apfnav standin SCENARIO``: a TurtleBot3 stand-in that talks like rmw_zenoh, for tests and demos.

Written from docs/ros2-wire.md and the TurtleBot3 facts: node ``turtlebot3_node`` publishes
``odom`` (nav_msgs/Odometry at ``--rate-hz``, 30 by default as in simulation, stamped with the
wall clock since the epoch like a real robot) and ``scan`` (LDS-01, 5 Hz, SensorDataQoS), and
subscribes ``cmd_vel`` (TwistStamped, as Jazzy's bringup does), with the tokens and attachments
rmw_zenoh uses. Its body is the sim's Waffle Pi (limits, 1 m/s² acceleration, the firmware's
500 ms command timeout; the sim's flags set them), its world and lidar the scenario's. ``--summary PATH``
writes every command it received, with the time of its own clock (the epoch seconds its odometry is
stamped with), when it stops.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from apfnav.common.argtypes import renamed
from apfnav.common.clock import RealTimePacer
from apfnav.common.keys import Keys
from apfnav.common.messages import Twist
from apfnav.common.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario
from apfnav.common.service import ServiceShell, add_scenario_argument
from apfnav.common.settings import add_struct_arguments, struct_from_args
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.ros2_bridge import mapping
from apfnav.services.ros2_bridge.service import RosNode, add_ros_arguments
from apfnav.services.ros2_bridge.wire import QOS_SENSOR_DATA
from apfnav.services.sim.core import SimConfig, WaffleSim

SERVICE = "standin"
NODE = "turtlebot3_node"
#: The stand-in's body: the sim's Waffle Pi, publishing odometry at 30 Hz as TurtleBot3 does in simulation.
STANDIN = SimConfig(rate_hz=30.0)


class StandIn:
    """The robot: steps its body in real time, publishes odom and scan, takes cmd_vel."""

    def __init__(self, shell: ServiceShell, node: RosNode, sim: WaffleSim) -> None:
        self.shell = shell
        self.sim = sim
        self.epoch_origin_s = time.time()
        self.received: list[tuple[float, float, float]] = []  # (own clock: epoch s, v, ω)
        self._lock = threading.Lock()
        self._odom = node.publisher("odom", mapping.ODOMETRY)
        self._scan = node.publisher("scan", mapping.LASER_SCAN, QOS_SENSOR_DATA)
        node.subscription("cmd_vel", mapping.TWIST_STAMPED, self.on_command)

    def on_command(self, message: object) -> None:
        twist = message.twist  # type: ignore[attr-defined]
        with self._lock:
            self.sim.accept_command(Twist(stamp=self.sim.stamp, v=twist.linear.x, omega=twist.angular.z))
            self.received.append((self.epoch_origin_s + self.sim.stamp, twist.linear.x, twist.angular.z))

    def publish(self) -> None:
        with self._lock:
            odom, scan = self.sim.odometry(), self.sim.scan()
        now = self.epoch_origin_s + odom.stamp  # a real robot stamps with its wall clock
        self._odom(mapping.odometry_to_ros(odom, header_time_s=now), now)
        if scan is not None:
            ros_scan = mapping.scan_to_ros(scan)
            ros_scan.header.stamp = mapping.ros_time(now)
            self._scan(ros_scan, now)

    def run(self) -> None:
        pacer = RealTimePacer(self.sim.config.period_s)
        while not self.shell.stop_event.is_set():
            self.publish()
            pacer.wait_next()
            with self._lock:
                self.sim.step()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO, what=": its world")
    add_struct_arguments(parser, SimConfig, defaults=STANDIN)
    parser.set_defaults(rate_hz=STANDIN.rate_hz)  # a TurtleBot3 in simulation publishes odometry at 30 Hz
    parser.add_argument(
        "--summary", type=Path, metavar="PATH", help="write the commands it received here when it stops (JSON)"
    )
    renamed(parser, "--record", "--summary")
    add_ros_arguments(parser)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        options = options_from_args(args, identity=SERVICE)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav standin: {exc}", file=sys.stderr)
        return 2
    sim = WaffleSim(scenario, struct_from_args(SimConfig, args))
    with ServiceShell.connect(SERVICE, options, Keys(args.ns)) as shell:
        shell.install_signal_handlers()
        node = RosNode(shell, int(args.domain), "/", name=NODE, wire=args.wire, dds_prefix=args.dds_prefix)
        robot = StandIn(shell, node, sim)
        shell.start_status()
        shell.set_state("running", f"a TurtleBot3 at {args.rate_hz:g} Hz in {scenario.name}")
        robot.run()
        if args.summary is not None:
            args.summary.write_text(json.dumps({"commands": robot.received, "rate_hz": args.rate_hz}))
    return shell.signals.exit_status()
