"""Interop with an rmw_zenoh implementation apfnav did not write: zenoh-ros2-sdk (PyPI) as a ROS 2 peer.

The SDK fetches message definitions from GitHub when it lacks them; there is no network here, so
its session is handed rosbags' Jazzy typestore (the same definitions) before any entity is made.
Its session config comes from the SDK, with multicast scouting off and the listener on loopback.
"""

import math
import threading
import time

import pytest

from apfnav.common.processes import apfnav_argv
from tests.integration.conftest import GraphWatcher, run_launcher

pytestmark = [pytest.mark.integration, pytest.mark.slow]
sdk = pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk is a test dependency (pip install -e '.[test]')")

TYPES = ["nav_msgs/msg/Odometry", "geometry_msgs/msg/TwistStamped"]


@pytest.fixture
def sdk_session(router, monkeypatch):
    from rosbags.typesys import Stores, get_typestore

    port = int(router.rsplit(":", 1)[1])
    monkeypatch.setenv(
        "ZENOH_CONFIG_OVERRIDE",
        'scouting/multicast/enabled=false;listen/endpoints=["tcp/127.0.0.1:0"];mode="peer"',
    )
    sdk.ZenohSession._instance = None
    session = sdk.ZenohSession.get_instance("127.0.0.1", port)
    session.store = get_typestore(Stores.ROS2_JAZZY)
    for name in TYPES:
        session._registered_types[name] = name
    yield session, port
    session.session.close()
    sdk.ZenohSession._instance = None


def type_hash(name):
    from apfnav.services.ros2_bridge.wire import type_hash as rihs

    return rihs(name)


def test_the_sdks_subscriber_decodes_apfnavs_mirrored_odom_and_cmd_vel(env, router, processes, sdk_session):
    _, port = sdk_session
    received = {"odom": [], "cmd_vel": []}
    lock = threading.Lock()

    def keep(name):
        def callback(message):
            with lock:
                received[name].append(message)

        return callback

    odom_sub = sdk.ROS2Subscriber("/odom", TYPES[0], keep("odom"), router_port=port, type_hash=type_hash(TYPES[0]))
    cmd_sub = sdk.ROS2Subscriber("/cmd_vel", TYPES[1], keep("cmd_vel"), router_port=port, type_hash=type_hash(TYPES[1]))
    with GraphWatcher.open(router) as watcher:
        processes.start("ros2", apfnav_argv("ros2", "--connect", router))
        watcher.wait_until(lambda w: "ros2_bridge" in w.alive, what="the ROS 2 bridge up")
        rc, summary, stderr = run_launcher(env, "paper_obstacle", "--lockstep", "--connect", router)
        assert rc == 0, stderr[-2000:]
        watcher.wait_until(
            lambda _w: (
                received["odom"]
                and received["odom"][-1].twist.twist.linear.x == 0.0
                and math.isclose(received["odom"][-1].pose.pose.position.x, summary.final_x, abs_tol=1e-9)
            ),
            timeout_s=20.0,
            what="the SDK decoding the last mirrored odometry",
        )
    for sub in (odom_sub, cmd_sub):
        sub.close()
    # The SDK's peer session may link up a little after the run starts: completeness (sequence 1..N)
    # is the hand-written subscriber's test; here, that the SDK decodes the run, to its last odometry.
    assert len(received["odom"]) >= 0.9 * summary.steps
    assert received["odom"][0].header.frame_id == "odom" and received["odom"][0].child_frame_id == "base_footprint"
    assert len(received["cmd_vel"]) >= 0.9 * summary.steps
    assert max(abs(m.twist.linear.x) for m in received["cmd_vel"]) <= 0.26 + 1e-9


def test_the_robot_role_accepts_the_sdks_odometry(router, processes, sdk_session):
    from apfnav.common.messages import Odometry
    from apfnav.services.ros2_bridge import mapping

    _, port = sdk_session
    publisher = sdk.ROS2Publisher("/odom", TYPES[0], router_port=port, type_hash=type_hash(TYPES[0]))
    store = sdk_session[0].store
    Time, Header = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    with GraphWatcher.open(router) as watcher:
        processes.start("ros2", apfnav_argv("ros2", "--role", "robot", "--connect", router))
        watcher.wait_until(lambda w: "ros2_bridge" in w.alive, what="the ROS 2 bridge up")
        epoch = 1_700_000_000
        k = 0
        while len(watcher.samples) < 25 and k < 1500:  # until the bridge has forwarded 25 (at 50 Hz, 30 s at most)
            message = mapping.odometry_to_ros(Odometry(stamp=0.0, x=0.01 * k, y=0.0, theta=0.0, v=0.3))
            message.header = Header(stamp=Time(sec=epoch + k // 50, nanosec=(k % 50) * 20_000_000), frame_id="odom")
            publisher.publish(
                header=message.header, child_frame_id=message.child_frame_id, pose=message.pose, twist=message.twist
            )
            k += 1
            time.sleep(0.02)  # a robot's 50 Hz, not a wait for anything
        samples = list(watcher.samples)
    publisher.close()
    assert len(samples) >= 25
    stamps = [stamp for stamp, _ in samples]
    assert stamps[0] == 0.0 and all(b > a for a, b in zip(stamps, stamps[1:], strict=False))  # rebased, increasing
    assert all(v == pytest.approx(0.3) for _, v in samples)


def test_the_sdks_service_client_sends_a_navigate_to_pose_goal_and_gets_its_result(router, processes, sdk_session):
    """The SDK (0.1.8) has no action client; its service client reaches an action's send_goal and
    get_result when given the action's type name, hash and request/response text."""
    import os

    import numpy as np
    from rosbags.typesys import get_types_from_msg

    from tests.integration.test_ros2_actions import HASH, start_robot

    session, port = sdk_session
    action = "nav2_msgs/action/NavigateToPose"
    goal_text = "geometry_msgs/msg/PoseStamped pose\nstring behavior_tree"
    result_text = "uint16 error_code\nstring error_msg"
    for name, text in ((f"{action}_Goal", goal_text), (f"{action}_Result", result_text)):
        (definition,) = get_types_from_msg(text, name).values()
        session.store.register({name: definition})

    def client(part, request, response, timeout_s):
        return sdk.ROS2ServiceClient(
            f"/navigate_to_pose/_action/{part}",
            f"{action}_{''.join(p.title() for p in part.split('_'))}",
            request_definition=request,
            response_definition=response,
            router_port=port,
            type_hash=HASH[part],
            timeout=timeout_s,
        )

    start_robot(processes, router)
    send = client(
        "send_goal",
        f"unique_identifier_msgs/msg/UUID goal_id\n{action}_Goal goal",
        "bool accepted\nbuiltin_interfaces/msg/Time stamp",
        5.0,
    )
    result = client(
        "get_result", "unique_identifier_msgs/msg/UUID goal_id", f"int8 status\n{action}_Result result", 90.0
    )
    types = session.store.types
    uuid = types["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(os.urandom(16), dtype=np.uint8).copy())
    pose = types["geometry_msgs/msg/PoseStamped"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="map"
        ),
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=1.7, y=0.0, z=0.0),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    with GraphWatcher.open(router) as watcher:
        watcher.wait_until(lambda w: {"ros2_bridge", "navigator"} <= w.alive, what="the bridge and the navigator up")
    accepted = send.call(goal_id=uuid, goal=types[f"{action}_Goal"](pose=pose, behavior_tree=""))
    assert accepted is not None and accepted.accepted
    done = result.call(goal_id=uuid)  # held by the server until the goal ends
    assert done is not None and done.status == 4 and done.result.error_code == 0
    for endpoint in (send, result):
        endpoint.close()
