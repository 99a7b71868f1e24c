"""``apfnav ros2``: apfnav's graph as ROS 2 (Jazzy, rmw_zenoh_cpp) topics on the same Zenoh network.

``--role mirror``: apfnav's sim appears as a TurtleBot3 to ROS 2 tools (``ros2 topic
echo``, RViz, Foxglove): ``robot/odom`` → ``odom`` (and ``tf`` odom → base_footprint,
and sim time on ``clock``), ``robot/scan`` → ``scan``, ``robot/cmd_vel`` → ``cmd_vel``,
``robot/desired_pose`` → ``desired_pose``, ``robot/route`` → ``plan`` (nav_msgs/Path).
The node ``apfnav_bridge`` declares its NN token and one MP token per topic, so ``ros2 node
list`` and ``ros2 topic list -t`` see it with the right types; every sample carries rmw_zenoh's 33-byte attachment
(sequence from 1, source time, the XXH3 GID of its MP token). The wire is
:mod:`apfnav.services.ros2_bridge.wire`, the message mapping
:mod:`apfnav.services.ros2_bridge.mapping`.

``--role robot``: apfnav drives a ROS 2 robot (:class:`RobotBridge`).

A fleet (a fleet scenario, ``--robots`` or ``--shard``) is mirrored robot by robot, each as a node
``apfnav_bridge`` in its own ROS namespace (``/r1/odom``, ``/r1/scan``, ...), over one session.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Literal

from apfnav.common.argtypes import renamed
from apfnav.common.codec import (
    DESIRED_POSE,
    OBSTACLE_MAP,
    ODOMETRY,
    ROUTE,
    SCAN,
    TRACKS,
    TWIST,
    InvalidMessageError,
    encode,
)
from apfnav.common.messages import DesiredPose, LaserScan, ObstacleMap, Odometry, RoutePlan, Tracks, Twist
from apfnav.common.service import ServiceSetup, ServiceShell, add_scenario_arguments, run_service
from apfnav.common.transport import Request
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.apf.route import Grid, RouteConfig
from apfnav.services.fleet import RobotShell, add_fleet_arguments, names_a_fleet, run_fleet_member
from apfnav.services.ros2_bridge import mapping
from apfnav.services.ros2_bridge.actions import ActionEntity
from apfnav.services.ros2_bridge.navigate import serve_navigation
from apfnav.services.ros2_bridge.wire import (
    QOS_RELIABLE_10,
    QOS_SENSOR_DATA,
    Attachment,
    PublisherWire,
    WireError,
    data_key,
    deserialize,
    endpoint_token,
    node_token,
    serialize,
    topic_path,
)

SERVICE = "ros2_bridge"
NODE = "apfnav_bridge"
DOMAIN_ENV = "ROS_DOMAIN_ID"


Wire = Literal["rmw_zenoh", "ros2dds"]
#: A service server's reply to one request (its response message), given once.
ServiceReply = Callable[[object], None]


class RosNode:
    """One ROS 2 node on a service shell's transport, in one of two wires.

    ``rmw_zenoh`` (ROS 2 nodes on rmw_zenoh_cpp): typed keys, liveliness tokens, attachments.
    ``ros2dds`` (a DDS robot behind zenoh-bridge-ros2dds): the key is the topic (under the bridge's
    namespace ``dds_prefix``, if any), the payload CDR, no attachment and no tokens.
    """

    def __init__(
        self,
        shell: ServiceShell,
        domain: int,
        namespace: str,
        name: str = NODE,
        wire: Wire = "rmw_zenoh",
        dds_prefix: str = "",
        ids: Iterator[int] | None = None,
    ) -> None:
        """``ids``: the session's entity ids, shared by the nodes of one session (a fleet's: one node per
        robot), as rmw_zenoh numbers a context's nodes and endpoints; alone, the node is 0."""
        self.shell = shell
        self.domain = domain
        self.namespace = namespace
        self.zid = shell.transport.zid()
        self.name = name
        self.wire = wire
        self.dds_prefix = dds_prefix.strip("/")
        self._ids = ids if ids is not None else itertools.count()
        self.node_id = next(self._ids)  # nid == eid for its NN token
        self._lock = threading.Lock()
        if wire == "rmw_zenoh":
            shell.transport.declare_token(node_token(domain, self.zid, self.node_id, name, namespace))

    def _endpoint(self, kind: str, topic: str, ros_type: str, qos: str) -> tuple[str, str, str | None]:
        """(topic path, data key, liveliness token or None) of a new endpoint."""
        path = topic_path(self.namespace, topic)
        if self.wire == "ros2dds":
            return path, "/".join(p for p in (self.dds_prefix, path) if p), None
        entity = next(self._ids)
        token = endpoint_token(
            kind, self.domain, self.zid, self.node_id, entity, self.name, path, ros_type, qos, self.namespace
        )
        return path, data_key(self.domain, path, ros_type), token

    def publisher(
        self,
        topic: str,
        ros_type: str,
        qos: str = QOS_RELIABLE_10,
        *,
        every_sample: bool = False,
        transient_local: bool = False,
    ) -> Callable[[object, float], None]:
        """A put(message, source time s) for ``topic`` (relative to the node's namespace).

        rmw_zenoh drops a sample when the link is congested (KEEP_LAST), and a dropped put still used
        its sequence number, so subscribers see a gap; ``every_sample`` blocks for room instead.
        ``transient_local`` (``qos`` should say so too): a late subscriber gets the last sample from
        the publisher's cache, as from rmw_zenoh's (docs/ros2-wire.md, "Transient local").
        """
        _, key, token = self._endpoint("MP", topic, ros_type, qos)
        wire = None
        if token is not None:
            self.shell.transport.declare_token(token)
            wire = PublisherWire(token)
        cache = 1 if transient_local else 0
        publisher = self.shell.transport.publisher(key, block_when_congested=every_sample, cache=cache)

        def put(message: object, source_time_s: float) -> None:
            payload = serialize(message, ros_type)
            with self._lock:  # one sequence per publisher, in put order
                attachment = wire.attachment(round(source_time_s * 1e9)) if wire is not None else None
                publisher.put(payload, attachment=attachment)
            self.shell.board.count(published=1)

        return put

    def subscription(
        self, topic: str, ros_type: str, handler: Callable[[object], None], qos: str = QOS_RELIABLE_10
    ) -> None:
        """Subscribe ``topic``; a sample without a valid attachment (rmw_zenoh) or with bad CDR is
        counted as rejected and dropped."""
        path, key, token = self._endpoint("MS", topic, ros_type, qos)

        def on_sample(_key: str, payload: bytes, attachment: bytes | None) -> None:
            self.shell.board.count(received=1)
            try:
                if token is not None:
                    Attachment.decode(attachment)
                message = deserialize(payload, ros_type)
            except WireError as exc:
                self.shell.board.error(f"{path}: {exc}", rejected=True)
                return
            try:
                handler(message)
            except (InvalidMessageError, ValueError) as exc:  # decodable, but not a valid apfnav message
                self.shell.board.error(f"{path}: {exc}", rejected=True)

        self.shell.transport.subscribe_attached(key, on_sample)
        if token is not None:
            self.shell.transport.declare_token(token)

    def service_server(self, name: str, entity: ActionEntity, handler: Callable[[object, ServiceReply], None]) -> None:
        """A ROS 2 service server on ``name`` (relative to the node's namespace), rmw_zenoh's way: a
        query without a valid attachment, empty, or not the request type is counted and never answered;
        ``handler(request, reply)`` may call ``reply(response)`` at once or later (get_result), once.
        Each reply echoes the query's sequence number and client GID, with the server's clock."""
        _, key, token = self._endpoint(entity.kind, name, entity.ros_type, entity.qos)
        request_type, response_type = entity.request_type, entity.response_type
        assert request_type is not None and response_type is not None

        def on_request(request: Request) -> None:
            self.shell.board.count(received=1)
            try:
                if not request.payload:
                    raise WireError("an empty request (rmw_zenoh drops it)")
                asked = Attachment.decode(request.attachment)
                message = deserialize(request.payload, request_type)
            except WireError as exc:
                self.shell.board.error(f"{name}: {exc}", rejected=True)
                request.finish()
                return

            def reply(response: object) -> None:
                attachment = Attachment(asked.sequence, time.time_ns(), asked.gid).encode()
                request.reply(serialize(response, response_type), attachment)
                request.finish()
                self.shell.board.count(published=1)

            handler(message, reply)

        self.shell.transport.answer_requests(key, on_request)
        if token is not None:
            self.shell.transport.declare_token(token)


#: Odometry kept by stamp to pair with map_pose (it comes a step or so after its odometry).
MAP_POSE_PAIRING = 16


class MirrorBridge:
    """apfnav's keys → ROS 2 topics (``--role mirror``)."""

    def __init__(self, shell: ServiceShell, node: RosNode, topics: dict[str, str], stamped_cmd_vel: bool) -> None:
        self.shell = shell
        self.stamped = stamped_cmd_vel
        cmd_type = mapping.TWIST_STAMPED if stamped_cmd_vel else mapping.TWIST
        # Every sample: the mirror is outside the loop (a blocked put delays only the mirror), and a ROS
        # tool counting sequence numbers should see the whole run. A start-of-run gap of a few odometry
        # samples was seen with rmw_zenoh's drop-on-congestion.
        publish = functools.partial(node.publisher, every_sample=True)
        self._odom = publish(topics["odom"], mapping.ODOMETRY)
        self._tf = publish("tf", mapping.TF_MESSAGE, "::,100:,:,:,,")
        self._clock = publish("clock", mapping.CLOCK, "2::,1:,:,:,,")
        self._scan = publish(topics["scan"], mapping.LASER_SCAN, QOS_SENSOR_DATA)
        self._cmd = publish(topics["cmd_vel"], cmd_type)
        self._desired = publish("desired_pose", mapping.POSE_STAMPED)
        self._plan = publish("plan", mapping.PATH)
        self._tracks = publish("tracks", mapping.MARKER_ARRAY)
        keys = shell.keys
        shell.subscribe(keys.odom, ODOMETRY, self.on_odom)
        shell.subscribe(keys.scan, SCAN, self.on_scan)
        shell.subscribe(keys.cmd_vel, TWIST, self.on_command)
        shell.subscribe(keys.desired_pose, DESIRED_POSE, self.on_desired)
        shell.subscribe(keys.route, ROUTE, self.on_route)
        shell.subscribe(keys.tracks, TRACKS, self.on_tracks)
        shell.subscribe(keys.map_pose, ODOMETRY, self.on_map_pose)
        self._odoms: dict[float, Odometry] = {}  # recent odometry by stamp, for map → odom
        shell.set_state("running", f"mirroring {keys.namespace} as ROS 2 node {NODE} (domain {node.domain})")

    def on_odom(self, odom: Odometry) -> None:
        self._odoms[odom.stamp] = odom
        while len(self._odoms) > MAP_POSE_PAIRING:
            del self._odoms[next(iter(self._odoms))]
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

    def on_route(self, plan: RoutePlan) -> None:
        self._plan(mapping.route_to_ros(plan), time.time())

    def on_tracks(self, tracks: Tracks) -> None:
        self._tracks(mapping.tracks_to_ros(tracks), time.time())

    def on_map_pose(self, map_pose: Odometry) -> None:
        """tf map → odom from a localizer's pose on the map and the odometry of the same stamp."""
        odom = self._odoms.get(map_pose.stamp)
        if odom is not None:
            self._tf(mapping.tf_to_ros(mapping.map_to_odom(map_pose, odom), "map", "odom"), time.time())


#: Map servers' QoS: reliable, transient-local, keep-last 1 (a late RViz gets the map).
QOS_MAP = ":1:,1:,:,:,,"


class MapMirror:
    """The world's map as the planner's route grid (P1) on ``map`` (nav_msgs/OccupancyGrid,
    transient-local), once the obstacle map is known (the sim's, or the robot role's scenario)."""

    def __init__(self, shell: ServiceShell, node: RosNode) -> None:
        self._map = node.publisher("map", mapping.OCCUPANCY_GRID, QOS_MAP, transient_local=True)
        self._last: ObstacleMap | None = None
        self._lock = threading.Lock()
        shell.subscribe(shell.keys.obstacles, OBSTACLE_MAP, self.on_map)
        shell.fetch(shell.keys.obstacles, OBSTACLE_MAP, self.on_map)

    def on_map(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            if obstacle_map == self._last:
                return  # the subscription and the query both brought it
            self._last = obstacle_map
        grid = Grid.from_map(obstacle_map, RouteConfig().resolution_m)
        message = mapping.occupancy_grid_to_ros(grid.occupied, grid.x0, grid.y0, grid.resolution_m, 0.0)
        self._map(message, time.time())


#: Commands older than this are never sent, and without a command for this long the robot gets a stop
#: (TurtleBot3's firmware stops after 500 ms without cmd_vel).
COMMAND_TIMEOUT_S = 0.5


class RobotBridge:
    """A ROS 2 robot driven by apfnav (``--role robot``).

    ROS ``odom`` → ``robot/odom`` and ``scan`` → ``robot/scan``, with the robot's epoch stamps rebased
    to its first odometry's (a scan before it is refused); a scan is stamped with the newest odometry
    at or before it (the pose it was taken from, as apfnav's contract wants). ``robot/cmd_vel`` → ROS
    ``cmd_vel``. Safety, stricter than the firmware: a stop at once when the controller's liveliness
    token vanishes, a stop when no command came for 0.5 s, a stop on shutdown; a command answering
    odometry older than 0.5 s is never sent. Given a scenario, it serves that scenario's obstacles (the map layer).
    """

    def __init__(
        self,
        shell: ServiceShell,
        node: RosNode,
        topics: dict[str, str],
        stamped: bool,
        controller: str,
        obstacle_map: ObstacleMap | None,
        scan_offset_x_m: float,
    ) -> None:
        self.shell = shell
        self.stamped = stamped
        self.controller = controller
        self.scan_offset_x_m = scan_offset_x_m
        self._rebase = mapping.StampRebaser()
        self._lock = threading.Lock()
        self._poses: list[float] = []  # recent odometry stamps (apfnav time), for stamping scans
        self._newest_odom_s = -1.0
        self._last_command_wall = time.monotonic()
        self._stopped_wall = -math.inf
        keys = shell.keys
        self._odom_out = shell.publisher(keys.odom)
        self._scan_out = shell.publisher(keys.scan)
        self._cmd = node.publisher(topics["cmd_vel"], mapping.TWIST_STAMPED if stamped else mapping.TWIST)
        if obstacle_map is not None:
            shell.serve(keys.obstacles, obstacle_map)
        shell.subscribe(keys.cmd_vel, TWIST, self.on_command)
        shell.watch_alive(self.on_alive)
        node.subscription(topics["odom"], mapping.ODOMETRY, self.on_ros_odom)
        node.subscription(topics["scan"], mapping.LASER_SCAN, self.on_ros_scan, QOS_SENSOR_DATA)
        threading.Thread(target=self._watchdog, name="ros2-watchdog", daemon=True).start()
        shell.set_state("running", f"driving a ROS 2 robot: {topics['odom']}, {topics['scan']} → {topics['cmd_vel']}")

    def on_ros_odom(self, message: object) -> None:
        stamp = self._rebase(message.header.stamp)  # type: ignore[attr-defined]
        with self._lock:
            if stamp <= self._newest_odom_s:
                raise InvalidMessageError(f"odometry stamp {stamp:.3f} s is not newer than the last one")
            self._newest_odom_s = stamp
            self._poses = [*self._poses[-63:], stamp]
        odom = ODOMETRY.decode(encode(mapping.odometry_from_ros(message, stamp)))  # NaN, absurd values: refused
        self._odom_out.put(odom)
        self.shell.note_stamp(stamp)

    def on_ros_scan(self, message: object) -> None:
        # Only odometry sets the origin: a scan seen first would make the first odometry's stamp nonzero.
        taken = self._rebase.of(message.header.stamp)  # type: ignore[attr-defined]
        if taken is None:
            raise InvalidMessageError("scan before any odometry: no pose to place it with")
        with self._lock:
            poses = [s for s in self._poses if s <= taken + 1e-6]
        if not poses:
            raise InvalidMessageError("scan older than every odometry seen: no pose to place it with")
        self._scan_out.put(mapping.scan_from_ros(message, poses[-1], self.scan_offset_x_m))

    def on_command(self, command: Twist) -> None:
        with self._lock:
            stale = command.stamp < self._newest_odom_s - COMMAND_TIMEOUT_S
        if stale:
            raise InvalidMessageError(f"cmd_vel answers odometry {command.stamp:.2f} s, over 0.5 s old")
        self._send(command.v, command.omega)
        with self._lock:
            self._last_command_wall = time.monotonic()

    def on_alive(self, service: str, alive: bool) -> None:
        if service == self.controller and not alive:
            self.shell.log.warning("controller %s is gone: stopping the robot", service)
            self.stop_robot()

    def stop_robot(self) -> None:
        self._send(0.0, 0.0)
        with self._lock:
            self._stopped_wall = time.monotonic()

    def _send(self, v: float, omega: float) -> None:
        self._cmd(mapping.twist_to_ros(Twist(stamp=0.0, v=v, omega=omega), self.stamped, now=time.time()), time.time())

    def _watchdog(self) -> None:
        while not self.shell.stop_event.wait(0.05):
            with self._lock:
                now = time.monotonic()
                silent = now - self._last_command_wall > COMMAND_TIMEOUT_S
                due = now - self._stopped_wall > COMMAND_TIMEOUT_S
            if silent and due:
                self.stop_robot()


def _domain(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f"ROS domain {value} is not in 0..232")
    return value


def add_ros_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every ROS 2 speaker takes: the domain and the wire."""
    parser.add_argument(
        "--domain",
        type=_domain,
        default=os.environ.get(DOMAIN_ENV, "0"),
        help=f"ROS_DOMAIN_ID (default ${DOMAIN_ENV} or 0)",
    )
    parser.add_argument(
        "--wire",
        choices=("rmw_zenoh", "ros2dds"),
        default="rmw_zenoh",
        help="rmw_zenoh: ROS 2 on rmw_zenoh_cpp; ros2dds: DDS behind zenoh-bridge-ros2dds (plain keys, no attachment)",
    )
    parser.add_argument("--dds-prefix", default="", help="ros2dds: the zenoh-bridge-ros2dds namespace, if any")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--role",
        choices=("mirror", "robot"),
        default="mirror",
        help="mirror: apfnav's sim as a ROS 2 robot; robot: apfnav drives a ROS 2 robot",
    )
    parser.add_argument(
        "--controller", default="lyapunov", metavar="SERVICE", help="robot role: whose liveliness the robot needs"
    )
    parser.add_argument(
        "--scan-offset-x-m",
        type=float,
        default=-0.064,
        metavar="X",
        help="robot role: the lidar's position ahead of the centre, m (Waffle Pi: -0.064)",
    )
    renamed(parser, "--scan-offset-x", "--scan-offset-x-m")
    add_ros_arguments(parser)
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
    add_scenario_arguments(parser)  # robot role: its obstacles are served as the map layer
    renamed(parser, "--map", "scenario")
    add_fleet_arguments(parser)  # mirror a fleet: each robot under /<name>
    add_connection_args(parser)


def ros_namespace(root: str, robot: str = "") -> str:
    """The ROS namespace of a robot's topics: ``--ros-ns``, and a fleet robot's name under it (``/r1``)."""
    parts = [p for p in (root.strip("/"), robot) if p]
    return "/" + "/".join(parts) if parts else "/"


def main(args: argparse.Namespace) -> int:
    namespace = ros_namespace(args.ros_ns)
    topics = {"odom": args.odom_topic, "scan": args.scan_topic, "cmd_vel": args.cmd_vel_topic}
    stamped = args.cmd_vel_type == "twist-stamped"
    if names_a_fleet(args):  # each robot a node in its own ROS namespace, over the process's one session
        if args.role != "mirror":
            print("apfnav ros2: a fleet is mirrored (--role mirror); --role robot drives one robot", file=sys.stderr)
            return 2
        ids = itertools.count()

        def build_robot(shell: RobotShell, _setup: ServiceSetup, _dispatch: object) -> MirrorBridge:
            where = ros_namespace(args.ros_ns, shell.name)
            node = RosNode(shell, int(args.domain), where, wire=args.wire, ids=ids)  # type: ignore[arg-type]
            bridge = MirrorBridge(shell, node, topics, stamped)  # type: ignore[arg-type]
            if args.wire == "rmw_zenoh":
                serve_navigation(shell, node)  # type: ignore[arg-type]
            MapMirror(shell, node)  # type: ignore[arg-type]
            return bridge

        return run_fleet_member(SERVICE, args, build_robot)  # type: ignore[arg-type]

    robot: RobotBridge | None = None

    def build(shell: ServiceShell, setup: ServiceSetup) -> object:
        nonlocal robot
        node = RosNode(shell, int(args.domain), namespace, wire=args.wire, dds_prefix=args.dds_prefix)
        if args.wire == "rmw_zenoh":
            serve_navigation(shell, node)
        if args.role == "mirror":
            bridge: object = MirrorBridge(shell, node, topics, stamped)
        else:
            obstacle_map = setup.scenario.obstacle_map() if setup.scenario else None
            robot = RobotBridge(shell, node, topics, stamped, args.controller, obstacle_map, args.scan_offset_x_m)
            bridge = robot
        MapMirror(shell, node)
        return bridge

    def on_shutdown(_shell: ServiceShell) -> None:
        if robot is not None:
            robot.stop_robot()  # the last thing the robot hears from apfnav is a stop
            time.sleep(0.1)

    return run_service(SERVICE, args, build, before_close=on_shutdown)
