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
