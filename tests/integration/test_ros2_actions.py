"""Nav2's NavigateToPose served by ``apfnav ros2`` to a ROS 2 client over rmw_zenoh, end to end.

The client here is written from docs/ros2-wire.md ("Services and actions") alone: keys, token,
GID, attachments and type hashes spelled out as the document gives them, CDR by a typestore of its
own with the document's registrations, not the bridge's encoder. It drives the stand-in TurtleBot3
(``apfnav standin``) through the bridge's robot role, with apfnav's planner, controller and a
navigator that waits for goals (``--no-mission``).
"""

import math
import os
import random
import struct
import threading
import time

import pytest
import zenoh
import zenoh.ext

from apfnav.common.processes import apfnav_argv
from apfnav.tools.launch import start_graph
from tests.integration.conftest import REPO, GraphWatcher
from tests.integration.test_ros2_robot import Drive, garbage

pytestmark = [pytest.mark.integration, pytest.mark.slow]
pytest.importorskip("rosbags", reason="the ros2 extra (pip install 'apfnav[ros2]')")
xxhash = pytest.importorskip("xxhash", reason="the ros2 extra (pip install 'apfnav[ros2]')")

SCENARIO = REPO / "tests" / "scenarios" / "ros2_pillar.toml"
# docs/ros2-wire.md, "An action on the wire" and "/goal_pose from RViz": types and hashes on the wire.
NTP = "nav2_msgs::action::dds_::NavigateToPose_"
HASH = {
    "send_goal": "RIHS01_a4fcb3bee1bf32e21a0e541a943b221aa0826996e2c98f079b47022b256f48b5",
    "cancel_goal": "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
    "get_result": "RIHS01_c407920357d566771e8882b4ef4d1f1a84ee922d609920ccd57faa6d6e391dc5",
    "feedback": "RIHS01_9d1f6fa2eb975ce733b419ac2e97b134d8ff92b6478b6559feed9a50bdfd82b3",
    "status": "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
    "goal_pose": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
}
WIRE_TYPE = {
    "send_goal": f"{NTP}SendGoal_",
    "cancel_goal": "action_msgs::srv::dds_::CancelGoal_",
    "get_result": f"{NTP}GetResult_",
    "feedback": f"{NTP}FeedbackMessage_",
    "status": "action_msgs::msg::dds_::GoalStatusArray_",
}
# The five entities' keys (domain 0, root namespace).
SEND_GOAL, CANCEL, GET_RESULT, FEEDBACK, STATUS = (
    f"0/navigate_to_pose/_action/{part}/{WIRE_TYPE[part]}/{HASH[part]}" for part in WIRE_TYPE
)
POSE_TYPE = "geometry_msgs::msg::dds_::PoseStamped_"
MAP = (
    "0/map/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
)
GOAL_POSE = f"0/goal_pose/{POSE_TYPE}/{HASH['goal_pose']}"
SUCCEEDED, CANCELED = 4, 5


def client_types():
    """A typestore of the client's own: the document's registration recipe for the types it uses."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)

    def reg(name, text):
        (definition,) = get_types_from_msg(text, name).values()
        ts.register({name: definition})  # under the name given (rosbags would put /srv/ names under /srv/msg/)

    a = "nav2_msgs/action/NavigateToPose"
    reg(f"{a}_Goal", "geometry_msgs/msg/PoseStamped pose\nstring behavior_tree")
    reg(f"{a}_Result", "uint16 error_code\nstring error_msg")
    reg(
        f"{a}_Feedback",
        "geometry_msgs/msg/PoseStamped current_pose\nbuiltin_interfaces/msg/Duration navigation_time\n"
        "builtin_interfaces/msg/Duration estimated_time_remaining\nint16 number_of_recoveries\n"
        "float32 distance_remaining",
    )
    reg(f"{a}_SendGoal_Request", f"unique_identifier_msgs/msg/UUID goal_id\n{a}_Goal goal")
    reg(f"{a}_SendGoal_Response", "bool accepted\nbuiltin_interfaces/msg/Time stamp")
    reg(f"{a}_GetResult_Request", "unique_identifier_msgs/msg/UUID goal_id")
    reg(f"{a}_GetResult_Response", f"int8 status\n{a}_Result result")
    reg(f"{a}_FeedbackMessage", f"unique_identifier_msgs/msg/UUID goal_id\n{a}_Feedback feedback")
    reg("action_msgs/srv/CancelGoal_Request", "action_msgs/msg/GoalInfo goal_info")
    reg("action_msgs/srv/CancelGoal_Response", "int8 return_code\naction_msgs/msg/GoalInfo[] goals_canceling")
    return ts, a


class Nav2Client:
    """A NavigateToPose client as rclcpp_action is on rmw_zenoh: an SC token, its GID, numbered queries."""

    def __init__(self, session):
        import numpy as np

        self.np = np
        self.session = session
        self.ts, self.action = client_types()
        self.t = self.ts.types
        zid = str(session.zid())
        token = (
            f"@ros2_lv/0/{zid}/0/11/SC/%/%/test_client/%navigate_to_pose%_action%send_goal/"
            f"{WIRE_TYPE['send_goal']}/{HASH['send_goal']}/::,10:,:,:,,"
        )
        self.token = session.liveliness().declare_token(token)
        self.gid = xxhash.xxh3_128(token.encode()).intdigest().to_bytes(16, "little")
        self.sequence = 0
        self.feedback, self.statuses = [], []
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(FEEDBACK, self._on_feedback),
            session.declare_subscriber(STATUS, self._on_status),
        ]

    def _on_feedback(self, sample):
        message = self.ts.deserialize_cdr(sample.payload.to_bytes(), f"{self.action}_FeedbackMessage")
        with self._lock:
            self.feedback.append((bytes(message.goal_id.uuid), message.feedback))

    def _on_status(self, sample):
        message = self.ts.deserialize_cdr(sample.payload.to_bytes(), "action_msgs/msg/GoalStatusArray")
        with self._lock:
            self.statuses.append({bytes(s.goal_info.goal_id.uuid): s.status for s in message.status_list})

    def _call(self, key, message, ros_type, response_type, timeout_s=10.0):
        """One service request: payload and a 33-byte attachment; the reply must echo number and GID."""
        self.sequence += 1
        attachment = struct.pack("<qqB16s", self.sequence, time.time_ns(), 16, self.gid)
        payload = bytes(self.ts.serialize_cdr(message, ros_type))
        replies = [r for r in self.session.get(key, payload=payload, attachment=attachment, timeout=timeout_s) if r.ok]
        assert len(replies) == 1, f"{len(replies)} replies on {key}"
        sequence, _, length, gid = struct.unpack("<qqB16s", replies[0].ok.attachment.to_bytes())
        assert (sequence, length, gid) == (self.sequence, 16, self.gid)
        return self.ts.deserialize_cdr(replies[0].ok.payload.to_bytes(), response_type)

    def uuid(self, raw):
        return self.t["unique_identifier_msgs/msg/UUID"](uuid=self.np.frombuffer(raw, dtype=self.np.uint8).copy())

    def pose(self, x, y, yaw, frame="map"):
        t = self.t
        return t["geometry_msgs/msg/PoseStamped"](
            header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=frame),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
            ),
        )

    def send_goal(self, goal_id, x, y, yaw=0.0, frame="map"):
        a = self.action
        goal = self.t[f"{a}_Goal"](pose=self.pose(x, y, yaw, frame), behavior_tree="")
        request = self.t[f"{a}_SendGoal_Request"](goal_id=self.uuid(goal_id), goal=goal)
        return self._call(SEND_GOAL, request, f"{a}_SendGoal_Request", f"{a}_SendGoal_Response").accepted

    def get_result(self, goal_id, timeout_s=120.0):
        a = self.action
        request = self.t[f"{a}_GetResult_Request"](goal_id=self.uuid(goal_id))
        return self._call(GET_RESULT, request, f"{a}_GetResult_Request", f"{a}_GetResult_Response", timeout_s)

    def cancel(self, goal_id):
        t = self.t
        info = t["action_msgs/msg/GoalInfo"](
            goal_id=self.uuid(goal_id), stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
        )
        request = t["action_msgs/srv/CancelGoal_Request"](goal_info=info)
        return self._call(CANCEL, request, "action_msgs/srv/CancelGoal_Request", "action_msgs/srv/CancelGoal_Response")

    def feedback_of(self, goal_id):
        with self._lock:
            return [f for g, f in self.feedback if g == goal_id]

    def server_seen(self):
        """rcl_action_server_is_available: SS tokens of the three services and MP of feedback and status."""
        tokens = [str(r.ok.key_expr) for r in self.session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        wanted = [
            ("/SS/", "%navigate_to_pose%_action%send_goal/"),
            ("/SS/", "%navigate_to_pose%_action%cancel_goal/"),
            ("/SS/", "%navigate_to_pose%_action%get_result/"),
            ("/MP/", "%navigate_to_pose%_action%feedback/"),
            ("/MP/", "%navigate_to_pose%_action%status/"),
        ]
        return all(any(kind in t and name in t for t in tokens) for kind, name in wanted)


def start_robot(processes, router):
    """The stand-in, the bridge in the robot role (serving the actions), a navigator waiting for
    goals, the planner and the controller."""
    connection = ["--connect", router]
    processes.start("standin", apfnav_argv("standin", str(SCENARIO), *connection))
    processes.start("ros2", apfnav_argv("ros2", "--role", "robot", str(SCENARIO), *connection))
    processes.start("navigator", apfnav_argv("navigator", str(SCENARIO), "--no-mission", *connection))
    start_graph(processes, str(SCENARIO), connection, members=("apf", "lyapunov"))


def wait(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {timeout_s} s")


@pytest.fixture
def served(router, processes):
    """(watcher, its drive, a client) once the robot's action server is seen as rclcpp would see it."""
    with GraphWatcher.open(router) as watcher:
        drive = Drive(watcher)
        start_robot(processes, router)
        client = Nav2Client(watcher.transport.session)
        wait(client.server_seen, 60.0, "the action server's five entities")
        yield watcher, drive, client


def test_navigate_to_pose_feedback_result_cancel_and_goal_pose_from_a_client_written_from_the_docs(served, capsys):
    watcher, drive, client = served
    # 1. A goal past the pillar: accepted, feedback at >= 2 Hz with the distance going down, SUCCEEDED.
    first = os.urandom(16)
    assert client.send_goal(first, 1.7, 0.0)
    result = client.get_result(first)
    assert (result.status, result.result.error_code) == (SUCCEEDED, 0), result
    feedback = client.feedback_of(first)
    times = [f.navigation_time.sec + f.navigation_time.nanosec * 1e-9 for f in feedback]
    distances = [f.distance_remaining for f in feedback]
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate >= 2.0 and distances[0] > 1.5 and distances[-1] < 0.1
    # Straight-line until the planner's first route (around the pillar) comes, along it from then on: one
    # rise at most, when the route replaces the line (however many feedbacks went before it).
    rises = [i for i, (a, b) in enumerate(zip(distances, distances[1:], strict=False)) if b > a + 0.01]
    assert len(rises) <= 1, distances
    if rises:
        assert all(d <= 1.7 + 1e-6 for d in distances[: rises[0] + 1]), distances
    final = drive.odoms[-1]
    assert math.hypot(final.x - 1.7, final.y) <= 0.05
    # The result goes before the status (rclcpp_action's order), on another key.
    wait(lambda: any(s.get(first) == SUCCEEDED for s in client.statuses), 5.0, "status SUCCEEDED")
    # 2. A second goal, canceled mid-way: CANCELED, and the robot stops.
    second = os.urandom(16)
    assert client.send_goal(second, 0.2, -0.8)
    wait(lambda: len(client.feedback_of(second)) >= 5, 30.0, "feedback of the second goal")
    canceled = client.cancel(second)
    assert canceled.return_code == 0 and [bytes(g.goal_id.uuid) for g in canceled.goals_canceling] == [second]
    result = client.get_result(second)
    assert result.status == CANCELED
    wait(lambda: abs(drive.odoms[-1].v) < 1e-3, 5.0, "the robot at rest after the cancel")
    assert client.cancel(second).return_code == 3  # already over: ERROR_GOAL_TERMINATED
    assert client.cancel(os.urandom(16)).return_code == 2  # never sent: ERROR_UNKNOWN_GOAL_ID
    # 3. A goal with a known id, one outside the workspace, one in an unknown frame: refused.
    assert not client.send_goal(first, 1.0, 0.0)
    assert not client.send_goal(os.urandom(16), 9.0, 0.0)
    assert not client.send_goal(os.urandom(16), 1.0, 0.0, frame="base_link")
    # 4. RViz's 2D Goal Pose: a PoseStamped on goal_pose drives the robot.
    zid = watcher.transport.zid()
    token = f"@ros2_lv/0/{zid}/0/12/MP/%/%/rviz/%goal_pose/{POSE_TYPE}/{HASH['goal_pose']}/::,5:,:,:,,"
    gid = xxhash.xxh3_128(token.encode()).intdigest().to_bytes(16, "little")
    pose = client.pose(0.6, -0.7, 0.0)
    payload = bytes(client.ts.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))
    watcher.transport.session.put(GOAL_POSE, payload, attachment=struct.pack("<qqB16s", 1, time.time_ns(), 16, gid))
    wait(
        lambda: any(v == SUCCEEDED for s in client.statuses for g, v in s.items() if g not in (first, second)),
        60.0,
        "the goal_pose goal succeeded",
    )
    final = drive.odoms[-1]
    assert math.hypot(final.x - 0.6, final.y + 0.7) <= 0.05
    # 5. The map, transient-local: a subscription made long after it was put still gets it.
    grids = []
    history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
    late = zenoh.ext.declare_advanced_subscriber(watcher.transport.session, MAP, grids.append, history=history)
    wait(lambda: grids, 10.0, "the map from the publisher's cache")
    late.undeclare()
    grid = client.ts.deserialize_cdr(grids[0].payload.to_bytes(), "nav_msgs/msg/OccupancyGrid")
    info = grid.info
    cells = grid.data.reshape(info.height, info.width)

    def cell(x, y):
        return cells[
            int((y - info.origin.position.y) / info.resolution), int((x - info.origin.position.x) / info.resolution)
        ]

    assert (info.width, info.height) == (80, 60) and math.isclose(info.resolution, 0.05, rel_tol=1e-6)
    assert cell(0.85, 0.12) == 100 and cell(0.0, 0.0) == 0 and cell(1.7, 0.0) == 0  # the pillar; start, goal
    with capsys.disabled():
        print(
            f"\n[NavigateToPose] {len(feedback)} feedback at {rate:.1f} Hz, distance {distances[0]:.2f} → "
            f"{distances[-1]:.3f} m; SUCCEEDED, then CANCELED; goal_pose reached"
        )


def test_ten_thousand_garbage_requests_and_samples_on_the_action_keys_change_nothing(served, processes, capsys):
    watcher, drive, client = served
    goal = os.urandom(16)
    assert client.send_goal(goal, 1.7, 0.0)
    rng = random.Random(5)
    session = watcher.transport.session
    goal_pose = session.declare_publisher(GOAL_POSE, congestion_control=zenoh.CongestionControl.BLOCK)
    replies, malformed, sent = [], 0, 0
    while sent < 10_000:
        for kind, (payload, attachment) in enumerate(garbage(rng)):
            # Kind 2 (a header, then 40 random bytes) can be a well-formed cancel or get_result of
            # some unknown goal: answered as such. Every other kind is malformed: never answered.
            malformed += kind != 2
            key = (SEND_GOAL, CANCEL, GET_RESULT, GOAL_POSE)[sent % 4] if kind != 2 else (CANCEL, GET_RESULT)[sent % 2]
            if key == GOAL_POSE:
                goal_pose.put(payload, attachment=attachment)
            else:
                session.get(
                    key,
                    lambda r, key=key, kind=kind: replies.append((key, kind, r)),
                    payload=payload,
                    attachment=attachment,
                    timeout=5.0,
                )
            sent += 1
    result = client.get_result(goal)
    assert result.status == SUCCEEDED
    rejected = watcher.wait_until(
        lambda w: (
            "ros2_bridge" in w.status
            and w.status["ros2_bridge"].rejected >= malformed
            and w.status["ros2_bridge"].rejected
        ),
        timeout_s=15.0,
        what="the bridge counting every malformed request",
    )
    time.sleep(1.0)
    final = drive.odoms[-1]
    answered = [(key, kind, r.ok.payload.to_bytes()) for key, kind, r in replies if r.ok is not None]
    assert all(kind == 2 for _, kind, _ in answered)
    for key, _, payload in answered:  # an unknown goal: ERROR_UNKNOWN_GOAL_ID, or status UNKNOWN
        code_or_status = payload[4]
        assert code_or_status == (2 if key == CANCEL else 0), (key, payload[:8])
    assert math.hypot(final.x - 1.7, final.y) <= 0.05 and processes.get("ros2").exited() is None
    with capsys.disabled():
        print(
            f"\n[NavigateToPose, garbage] {sent} bad requests and samples ({malformed} malformed, {rejected} "
            f"rejected, {len(answered)} well-formed for unknown goals answered as such), SUCCEEDED"
        )
