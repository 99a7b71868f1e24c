"""ROS 2 over Zenoh, byte for byte against the examples of docs/ros2-wire.md (rmw_zenoh_cpp, Jazzy)."""

import math

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros2 extra (pip install 'apfnav[ros2]') brings rosbags and xxhash")

from apfnav.common.messages import DesiredPose, LaserScan, Odometry, RoutePlan, Twist
from apfnav.services.ros2_bridge import mapping
from apfnav.services.ros2_bridge.wire import (
    QOS_RELIABLE_10,
    Attachment,
    PublisherWire,
    WireError,
    data_key,
    deserialize,
    endpoint_token,
    gid,
    node_token,
    serialize,
    topic_path,
    type_hash,
)

HASHES = {
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "sensor_msgs/msg/LaserScan": "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "rosgraph_msgs/msg/Clock": "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}
ZID = "97968efdb36920e79930c3e6d5b4f217"
TELEOP_TOKEN = (
    "@ros2_lv/0/a1b2c3d4e5f60718293a4b5c6d7e8f90/0/10/MP/%/%/teleop/%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/"
    "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64/::,10:,:,:,,"
)
TWIST_STAMPED_BYTES = bytes.fromhex(
    "00010000 00f15365 15cd5b07 0a000000 62617365 5f6c696e 6b000000 9a999999"
    "9999b93f 00000000 00000000 00000000 00000000 00000000 00000000 00000000"
    "00000000 00000000 0000e03f".replace(" ", "")
)
ATTACHMENT_BYTES = bytes.fromhex(
    "0100000000000000 15cd853dfe9c9717 10 d0f3f4b274c71549c3fda9608bf659b8".replace(" ", "")
)


@pytest.mark.parametrize(("ros_type", "expected"), HASHES.items())
def test_type_hashes_are_jazzys(ros_type, expected):
    assert type_hash(ros_type) == expected


def test_data_keys_as_rmw_zenoh_writes_them():
    assert data_key(0, "cmd_vel", "geometry_msgs/msg/TwistStamped") == (
        "0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/" + HASHES["geometry_msgs/msg/TwistStamped"]
    )
    assert data_key(0, topic_path("/robot1", "cmd_vel"), "nav_msgs/msg/Odometry").startswith("0/robot1/cmd_vel/")
    assert topic_path("/", "/scan") == "scan" and topic_path("", "odom") == "odom"


def test_liveliness_tokens_match_the_turtlebot3_examples():
    assert node_token(0, ZID, 0, "turtlebot3_node") == f"@ros2_lv/0/{ZID}/0/0/NN/%/%/turtlebot3_node"
    odom = endpoint_token("MP", 0, ZID, 0, 3, "turtlebot3_node", "odom", "nav_msgs/msg/Odometry")
    assert odom == (
        f"@ros2_lv/0/{ZID}/0/3/MP/%/%/turtlebot3_node/%odom/nav_msgs::msg::dds_::Odometry_/"
        + HASHES["nav_msgs/msg/Odometry"]
        + "/::,10:,:,:,,"
    )
    assert len(odom.split("/")) == 13 and len(node_token(0, ZID, 0, "n").split("/")) == 9
    cmd = endpoint_token("MS", 0, ZID, 0, 5, "turtlebot3_node", "/cmd_vel", "geometry_msgs/msg/TwistStamped")
    assert "/MS/%/%/turtlebot3_node/%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/" in cmd
    nested = endpoint_token(
        "MP", 0, ZID, 1, 2, "bridge", "robot1/odom", "nav_msgs/msg/Odometry", QOS_RELIABLE_10, "/robot1"
    )
    assert "/MP/%/%robot1/bridge/%robot1%odom/" in nested


def test_the_gid_of_the_example_token():
    assert gid(TELEOP_TOKEN).hex() == "d0f3f4b274c71549c3fda9608bf659b8"


def test_twist_stamped_cdr_is_the_example_byte_for_byte():
    message = mapping.twist_to_ros(Twist(stamp=0.0, v=0.1, omega=0.5))
    message.header.stamp = type(message.header.stamp)(sec=1700000000, nanosec=123456789)  # beyond a double's ns
    payload = serialize(message, mapping.TWIST_STAMPED)
    assert len(payload) == 76 and payload == TWIST_STAMPED_BYTES
    back = deserialize(TWIST_STAMPED_BYTES, mapping.TWIST_STAMPED)
    assert (back.header.frame_id, back.twist.linear.x, back.twist.angular.z) == ("base_link", 0.1, 0.5)


def test_the_attachment_is_the_example_byte_for_byte_and_sequences_start_at_one():
    assert Attachment(1, 1700000000123456789, gid(TELEOP_TOKEN)).encode() == ATTACHMENT_BYTES
    publisher = PublisherWire(TELEOP_TOKEN)
    first, second = publisher.attachment(1700000000123456789), publisher.attachment(5)
    assert first == ATTACHMENT_BYTES and Attachment.decode(second).sequence == 2


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (None, "no attachment"),
        (ATTACHMENT_BYTES[:-1], "32 bytes"),
        (ATTACHMENT_BYTES[:16] + b"\x18" + ATTACHMENT_BYTES[17:], "GID length 24"),
        (b"\xff" * 8 + ATTACHMENT_BYTES[8:], "sequence number -1 is negative"),
    ],
)
def test_malformed_attachments_are_refused(data, reason):
    with pytest.raises(WireError, match=reason):
        Attachment.decode(data)


def test_a_publisher_counting_from_0_is_accepted():
    # zenoh-ros2-sdk numbers its samples from 0 where rmw_zenoh starts at 1: both are ROS 2 peers.
    assert Attachment.decode(b"\x00" * 8 + ATTACHMENT_BYTES[8:]).sequence == 0


def test_odometry_cdr_has_the_layout_of_the_example():
    odom = Odometry(stamp=12.5, x=1.0, y=2.0, theta=0.7, v=0.2, omega=-0.3)
    payload = serialize(mapping.odometry_to_ros(odom), mapping.ODOMETRY)
    assert len(payload) == 724
    assert payload[0x0C:0x14] == b"\x05\x00\x00\x00odom"  # frame_id length 5 incl. NUL
    assert np.frombuffer(payload[0x2C:0x34], "<f8")[0] == 1.0  # pose.position.x at 0x2c
    assert np.frombuffer(payload[0x184:0x18C], "<f8")[0] == pytest.approx(0.2)  # twist.linear.x at 0x184
    back = mapping.odometry_from_ros(deserialize(payload, mapping.ODOMETRY), 12.5)
    assert back == Odometry(stamp=12.5, x=1.0, y=2.0, theta=pytest.approx(0.7), v=0.2, omega=-0.3)


@pytest.mark.parametrize("theta", np.linspace(-math.pi + 1e-6, math.pi - 1e-6, 9))
def test_yaw_survives_the_quaternion(theta):
    q = mapping.odometry_to_ros(Odometry(stamp=0.0, x=0.0, y=0.0, theta=theta)).pose.pose.orientation
    assert mapping.yaw_of(q) == pytest.approx(theta)


def test_a_scan_round_trips_with_its_infinities_and_a_ros_nan_is_no_return():
    ranges = [1.5] * 357 + [math.inf, -math.inf, 0.2]
    scan = LaserScan(
        stamp=3.2,
        angle_min_rad=0.0,
        angle_max_rad=2 * math.pi * 359 / 360,
        angle_increment_rad=2 * math.pi / 360,
        range_min_m=0.12,
        range_max_m=3.5,
        ranges_m=ranges,
    )
    ros = deserialize(serialize(mapping.scan_to_ros(scan), mapping.LASER_SCAN), mapping.LASER_SCAN)
    assert ros.header.frame_id == "base_scan" and len(ros.ranges) == 360
    back = mapping.scan_from_ros(ros, 3.2)
    assert back.ranges_m[-3:] == [math.inf, -math.inf, pytest.approx(0.2)]
    ros.ranges = ros.ranges.copy()
    ros.ranges[0] = np.nan
    assert mapping.scan_from_ros(ros, 3.2).ranges_m[0] == math.inf


def test_desired_pose_clock_and_tf():
    pose = deserialize(
        serialize(mapping.pose_to_ros(DesiredPose(stamp=1.5, x=1.0, y=2.0, theta=0.3)), mapping.POSE_STAMPED),
        mapping.POSE_STAMPED,
    )
    assert (pose.header.frame_id, pose.pose.position.y) == ("odom", 2.0)
    clock = deserialize(serialize(mapping.clock_to_ros(2.75), mapping.CLOCK), mapping.CLOCK)
    assert (clock.clock.sec, clock.clock.nanosec) == (2, 750_000_000)
    tf = mapping.tf_to_ros(Odometry(stamp=1.0, x=3.0, y=4.0, theta=1.0))
    assert tf.transforms[0].child_frame_id == "base_footprint" and tf.transforms[0].transform.translation.x == 3.0


def test_the_route_is_a_path_in_odom_whose_poses_face_along_it():
    plan = RoutePlan(stamp=2.0, version=3, mode="route", xs=[0.0, 1.0, 1.0], ys=[0.0, 0.0, 1.0], length_m=2.0)
    path = deserialize(serialize(mapping.route_to_ros(plan), mapping.PATH), mapping.PATH)
    assert path.header.frame_id == "odom" and (path.header.stamp.sec, len(path.poses)) == (2, 3)
    assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    yaws = [2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in path.poses]
    assert yaws == pytest.approx([0.0, math.pi / 2, math.pi / 2])
    empty = mapping.route_to_ros(RoutePlan(stamp=0.0, version=1, mode="direct"))
    assert empty.poses == []


def test_tracks_are_a_marker_array_a_cylinder_and_an_arrow_each_after_clearing_the_old():
    from apfnav.common.messages import TrackedMover, Tracks

    mover = TrackedMover(id=4, x=1.0, y=2.0, vx=0.3, vy=0.0, radius=0.25, covariance=[0.0] * 16)
    wire = serialize(mapping.tracks_to_ros(Tracks(stamp=1.5, tracks=[mover])), mapping.MARKER_ARRAY)
    markers = deserialize(wire, mapping.MARKER_ARRAY).markers
    assert [(m.ns, m.type, m.action) for m in markers] == [
        ("tracks", mapping.CYLINDER, mapping.DELETEALL),
        ("tracks", mapping.CYLINDER, mapping.ADD),
        ("tracks/velocity", mapping.ARROW, mapping.ADD),
    ]
    cylinder, arrow = markers[1], markers[2]
    assert cylinder.header.frame_id == "odom" and cylinder.id == 4 and cylinder.scale.x == pytest.approx(0.5)
    assert (cylinder.pose.position.x, cylinder.pose.position.y) == (1.0, 2.0)
    assert [(p.x, p.y) for p in arrow.points] == [(1.0, 2.0), (1.3, 2.0)]
    assert mapping.tracks_to_ros(Tracks(stamp=2.0)).markers[0].action == mapping.DELETEALL


def test_a_robots_epoch_stamps_are_rebased_to_its_first():
    rebase = mapping.StampRebaser()
    assert rebase(mapping.ros_time(1700000000.5)) == 0.0
    assert rebase(mapping.ros_time(1700000000.52)) == pytest.approx(0.02)


@pytest.mark.parametrize("payload", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 10, b"garbage!"])
def test_undecodable_cdr_is_a_wire_error(payload):
    with pytest.raises(WireError):
        deserialize(payload, mapping.ODOMETRY)


def test_a_ros2dds_node_puts_plain_topic_keys_without_attachments_or_tokens():
    from apfnav.common.keys import Keys
    from apfnav.common.service import ServiceShell
    from apfnav.common.transport import LoopbackBus
    from apfnav.services.ros2_bridge.service import RosNode

    bus = LoopbackBus()
    shell = ServiceShell("ros2_bridge", bus.endpoint(), Keys())
    watched = []
    bus.endpoint().watch_tokens("@ros2_lv/**", lambda key, alive: watched.append(key))
    node = RosNode(shell, 0, "/", wire="ros2dds", dds_prefix="/robot1/")
    put = node.publisher("odom", mapping.ODOMETRY)
    put(mapping.odometry_to_ros(Odometry(stamp=1.0, x=1.0, y=0.0, theta=0.0)), 1.0)
    (key, payload), index = bus.log[-1], len(bus.log) - 1
    assert key == "robot1/odom" and index not in bus.attachments and watched == []
    assert deserialize(payload, mapping.ODOMETRY).pose.pose.position.x == 1.0
    rmw = RosNode(shell, 0, "/")
    rmw.publisher("odom", mapping.ODOMETRY)(mapping.odometry_to_ros(Odometry(stamp=1.0, x=1.0, y=0.0, theta=0.0)), 1.0)
    assert (
        bus.log[-1][0].startswith("0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
        and len(bus.log) - 1 in bus.attachments
    )
    assert any("/NN/" in k for k in watched) and any("/MP/" in k for k in watched)


def test_a_localizer_s_pose_on_the_map_is_tf_map_to_odom():
    """(Z2) as tf: T = map_pose ∘ odom⁻¹, parent map, child odom; T ∘ odom is the pose on the map again."""
    from apfnav.common.localize import compose

    odom = Odometry(stamp=3.0, x=2.0, y=1.0, theta=0.4)
    map_pose = Odometry(stamp=3.0, x=2.1, y=0.95, theta=0.43)
    correction = mapping.map_to_odom(map_pose, odom)
    assert compose((correction.x, correction.y, correction.theta), (odom.x, odom.y, odom.theta)) == pytest.approx(
        (map_pose.x, map_pose.y, map_pose.theta)
    )
    tf = deserialize(serialize(mapping.tf_to_ros(correction, "map", "odom"), mapping.TF_MESSAGE), mapping.TF_MESSAGE)
    (stamped,) = tf.transforms
    assert (stamped.header.frame_id, stamped.child_frame_id) == ("map", "odom")
    assert stamped.transform.translation.x == pytest.approx(correction.x)


def test_the_robot_bridge_takes_its_time_origin_from_the_first_odometry_not_a_scan_before_it():
    """Its subscriptions come up one by one: a scan seen before any odometry must not shift the origin."""
    from apfnav.common.codec import ODOMETRY, InvalidMessageError
    from apfnav.common.keys import Keys
    from apfnav.common.messages import LaserScan
    from apfnav.common.service import ServiceShell
    from apfnav.common.transport import LoopbackBus
    from apfnav.services.ros2_bridge.service import RobotBridge, RosNode

    bus = LoopbackBus()
    shell = ServiceShell("ros2_bridge", bus.endpoint(), Keys())
    odoms = []
    bus.endpoint().subscribe("robot/odom", lambda _key, payload: odoms.append(ODOMETRY.decode(payload)))
    topics = {"odom": "odom", "scan": "scan", "cmd_vel": "cmd_vel"}
    bridge = RobotBridge(shell, RosNode(shell, 0, "/"), topics, True, "lyapunov", None, 0.0)
    t0 = 1700000000.0
    scan = mapping.scan_to_ros(LaserScan(0.0, 0.0, 0.0, 1.0, 0.1, 3.5, [1.0]))
    scan.header.stamp = mapping.ros_time(t0)
    with pytest.raises(InvalidMessageError, match="before any odometry"):
        bridge.on_ros_scan(scan)
    for k in (1, 2):
        bridge.on_ros_odom(
            mapping.odometry_to_ros(Odometry(stamp=0.0, x=0.0, y=0.0, theta=0.0), header_time_s=t0 + k / 30)
        )
    assert [o.stamp for o in odoms] == [0.0, pytest.approx(1 / 30)]
