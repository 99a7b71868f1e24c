"""``apfnav ros2``: apfnav's graph as ROS 2 (Jazzy, rmw_zenoh_cpp) topics on the same Zenoh network.

``--role mirror``: apfnav's sim appears as a TurtleBot3 to ROS 2 tools (``ros2 topic
echo``, RViz, Foxglove): ``robot/odom`` → ``odom`` (and ``tf`` odom → base_footprint,
and sim time on ``clock``), ``robot/scan`` → ``scan``, ``robot/cmd_vel`` → ``cmd_vel``,
``robot/desired_pose`` → ``desired_pose``. The node ``apfnav_bridge`` declares its NN
token and one MP token per topic, so ``ros2 node list`` and ``ros2 topic list -t``
see it with the right types; every sample carries rmw_zenoh's 33-byte attachment
(sequence from 1, source time, the XXH3 GID of its MP token). The wire is
:mod:`apfnav.services.ros2_bridge.wire`, the message mapping
:mod:`apfnav.services.ros2_bridge.mapping`.

Driving a ROS 2 robot (``--role robot``) is not built yet.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from collections.abc import Callable

from apfnav.common.codec import DESIRED_POSE, ODOMETRY, SCAN, TWIST
from apfnav.common.messages import DesiredPose, LaserScan, Odometry, Twist
from apfnav.common.service import ServiceSetup, ServiceShell, add_scenario_arguments, run_service
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.ros2_bridge import mapping
from apfnav.services.ros2_bridge.wire import (
    QOS_RELIABLE_10,
    QOS_SENSOR_DATA,
    PublisherWire,
    data_key,
    endpoint_token,
    node_token,
    serialize,
    topic_path,
)

SERVICE = "ros2_bridge"
NODE = "apfnav_bridge"
DOMAIN_ENV = "ROS_DOMAIN_ID"


class RosNode:
    """One ROS 2 node on a service shell's transport: its token, and publishers that speak rmw_zenoh."""

    def __init__(self, shell: ServiceShell, domain: int, namespace: str, zid: str) -> None:
        self.shell = shell
        self.domain = domain
        self.namespace = namespace
        self.zid = zid
        self._next_entity = 1  # the node is entity 0 (nid == eid for its NN token)
        self._lock = threading.Lock()
        shell.transport.declare_token(node_token(domain, zid, 0, NODE, namespace))

    def publisher(self, topic: str, ros_type: str, qos: str = QOS_RELIABLE_10) -> Callable[[object, float], None]:
        """A put(message, source time s) for ``topic`` (relative to the node's namespace)."""
        path = topic_path(self.namespace, topic)
        token = endpoint_token(
            "MP", self.domain, self.zid, 0, self._next_entity, NODE, path, ros_type, qos, self.namespace
        )
        self._next_entity += 1
        self.shell.transport.declare_token(token)
        wire = PublisherWire(token)
        publisher = self.shell.transport.publisher(data_key(self.domain, path, ros_type))

        def put(message: object, source_time_s: float) -> None:
            payload = serialize(message, ros_type)
            with self._lock:  # one sequence per publisher, in put order
                publisher.put(payload, attachment=wire.attachment(round(source_time_s * 1e9)))
            self.shell.board.count(published=1)

        return put


class MirrorBridge:
    """apfnav's keys → ROS 2 topics (``--role mirror``)."""

    def __init__(self, shell: ServiceShell, node: RosNode, topics: dict[str, str], stamped_cmd_vel: bool) -> None:
        self.shell = shell
        self.stamped = stamped_cmd_vel
        cmd_type = mapping.TWIST_STAMPED if stamped_cmd_vel else mapping.TWIST
        self._odom = node.publisher(topics["odom"], mapping.ODOMETRY)
        self._tf = node.publisher("tf", mapping.TF_MESSAGE, "::,100:,:,:,,")
        self._clock = node.publisher("clock", mapping.CLOCK, "2::,1:,:,:,,")
        self._scan = node.publisher(topics["scan"], mapping.LASER_SCAN, QOS_SENSOR_DATA)
        self._cmd = node.publisher(topics["cmd_vel"], cmd_type)
        self._desired = node.publisher("desired_pose", mapping.POSE_STAMPED)
        keys = shell.keys
        shell.subscribe(keys.odom, ODOMETRY, self.on_odom)
        shell.subscribe(keys.scan, SCAN, self.on_scan)
        shell.subscribe(keys.cmd_vel, TWIST, self.on_command)
        shell.subscribe(keys.desired_pose, DESIRED_POSE, self.on_desired)
        shell.set_state("running", f"mirroring {keys.namespace} as ROS 2 node {NODE} (domain {node.domain})")

    def on_odom(self, odom: Odometry) -> None:
        now = time.time()
        self._clock(mapping.clock_to_ros(odom.stamp), now)
        self._odom(mapping.odometry_to_ros(odom), now)
        self._tf(mapping.tf_to_ros(odom), now)
        self.shell.note_stamp(odom.stamp)

    def on_scan(self, scan: LaserScan) -> None:
        self._scan(mapping.scan_to_ros(scan), time.time())

    def on_command(self, command: Twist) -> None:
        self._cmd(mapping.twist_to_ros(command, self.stamped), time.time())

    def on_desired(self, desired: DesiredPose) -> None:
        self._desired(mapping.pose_to_ros(desired), time.time())


def _domain(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f"ROS domain {value} is not in 0..232")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--role", choices=("mirror",), default="mirror", help="mirror: apfnav's sim as a ROS 2 robot")
    parser.add_argument(
        "--domain",
        type=_domain,
        default=os.environ.get(DOMAIN_ENV, "0"),
        help=f"ROS_DOMAIN_ID (default ${DOMAIN_ENV} or 0)",
    )
    parser.add_argument("--ros-ns", default="/", help="ROS namespace of the topics (default: the root)")
    parser.add_argument("--odom-topic", default="odom")
    parser.add_argument("--scan-topic", default="scan")
    parser.add_argument("--cmd-vel-topic", default="cmd_vel")
    parser.add_argument(
        "--cmd-vel-type",
        choices=("twist-stamped", "twist"),
        default="twist-stamped",
        help="TwistStamped as TurtleBot3 Jazzy expects, or Twist for Humble-era robots",
    )
    add_scenario_arguments(parser)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    namespace = "/" + args.ros_ns.strip("/") if args.ros_ns.strip("/") else "/"

    def build(shell: ServiceShell, setup: ServiceSetup) -> MirrorBridge:
        session = getattr(shell.transport, "session", None)
        zid = str(session.zid()) if session is not None else "0" * 32
        node = RosNode(shell, int(args.domain), namespace, zid)
        topics = {"odom": args.odom_topic, "scan": args.scan_topic, "cmd_vel": args.cmd_vel_topic}
        return MirrorBridge(shell, node, topics, args.cmd_vel_type == "twist-stamped")

    return run_service(SERVICE, args, build)
