"""``apfnav ros2 --role robot``: apfnav drives a TurtleBot3 that speaks rmw_zenoh (the stand-in), end to end."""

import json
import math
import random
import threading

import pytest
import zenoh

from apfnav.common.codec import ODOMETRY, TWIST, InvalidMessageError
from apfnav.common.processes import apfnav_argv
from apfnav.common.scenario import load_scenario
from apfnav.services.graph import GraphSettings
from apfnav.tools.launch import start_graph
from tests.integration.conftest import REPO, GraphWatcher

pytestmark = [pytest.mark.integration, pytest.mark.slow]
pytest.importorskip("rosbags", reason="the ros2 extra (pip install 'apfnav[ros2]')")

SCENARIO = REPO / "tests" / "scenarios" / "ros2_pillar.toml"


class Drive:
    """apfnav's side of the drive: the odometry the bridge publishes and the controller's commands."""

    def __init__(self, watcher: GraphWatcher):
        self.odoms, self.states = [], []
        self._lock = threading.Lock()
        watcher.transport.subscribe(watcher_keys().odom, self._on_odom)
        watcher.transport.subscribe(watcher_keys().cmd_vel, self._on_command)

    def _on_odom(self, _key, payload):
        try:
            odom = ODOMETRY.decode(payload)
        except InvalidMessageError:
            return
        with self._lock:
            self.odoms.append(odom)

    def _on_command(self, _key, payload):
        try:
            command = TWIST.decode(payload)
        except InvalidMessageError:
            return
        with self._lock:
            self.states.append(command.state)

    def reached(self, _watcher):
        with self._lock:
            return "goal_reached" in self.states


def watcher_keys():
    from apfnav.common.keys import Keys

    return Keys()


def start_robot(processes, router, mode, record=None, wire="rmw_zenoh"):
    """The stand-in, the bridge in the robot role, and apfnav's planner and controller."""
    connection = ["--connect", router]
    recording = ["--summary", str(record)] if record else []
    processes.start("standin", apfnav_argv("standin", str(SCENARIO), "--wire", wire, *recording, *connection))
    map_args = [str(SCENARIO)] if mode == "map" else []
    processes.start("ros2", apfnav_argv("ros2", "--role", "robot", "--wire", wire, *map_args, *connection))
    start_graph(
        processes, str(SCENARIO), connection, GraphSettings(obstacles=mode), members=("apf", "lyapunov", "navigator")
    )


def clearance(odom, scenario):
    c = scenario.obstacles[0]
    return math.hypot(odom.x - c.x, odom.y - c.y) - c.radius - scenario.robot_radius


@pytest.mark.parametrize(
    ("mode", "wire"), [("map", "rmw_zenoh"), ("scan", "rmw_zenoh"), ("map", "ros2dds")], ids=["map", "scan", "ros2dds"]
)
def test_apfnav_drives_the_standin_turtlebot3_past_a_pillar_to_its_goal(mode, wire, router, processes, capsys):
    scenario = load_scenario(SCENARIO)
    with GraphWatcher.open(router) as watcher:
        drive = Drive(watcher)
        start_robot(processes, router, mode, wire=wire)
        watcher.wait_until(drive.reached, timeout_s=90.0, what="the controller reporting the goal reached")
        odoms = list(drive.odoms)
    goal = scenario.goal
    final = odoms[-1]
    error = math.hypot(final.x - goal.x, final.y - goal.y)
    within = next(o.stamp for o in odoms if math.hypot(o.x - goal.x, o.y - goal.y) <= 0.05)
    closest = min(clearance(o, scenario) for o in odoms)
    assert error <= 0.05 and closest >= 0.05, (error, closest)
    assert odoms[0].stamp == 0.0 and all(b.stamp > a.stamp for a, b in zip(odoms, odoms[1:], strict=False))
    rate = (len(odoms) - 1) / (odoms[-1].stamp - odoms[0].stamp)
    assert 25.0 < rate < 35.0  # the stand-in's 30 Hz, not the sim's 50
    with capsys.disabled():
        print(
            f"\n[stand-in, {mode} mode] within 5 cm at {within:.2f} s (robot clock), final error "
            f"{error * 1000:.1f} mm, min clearance {closest:.3f} m, odometry {rate:.1f} Hz"
        )


class RobotClock:
    """The stand-in's own clock as it tells it: the header stamp of its latest ROS odometry (epoch s)."""

    def __init__(self, watcher: GraphWatcher):
        from apfnav.services.ros2_bridge import mapping, wire

        self.latest = None
        self._decode = lambda payload: mapping.seconds_of(wire.deserialize(payload, mapping.ODOMETRY).header.stamp)
        watcher.transport.subscribe(wire.data_key(0, "odom", mapping.ODOMETRY), self._on_odom)

    def _on_odom(self, _key, payload):
        self.latest = self._decode(payload)


def test_killing_the_controller_stops_the_standin_within_half_a_second(router, processes, tmp_path, capsys):
    record = tmp_path / "commands.json"
    with GraphWatcher.open(router) as watcher:
        drive, clock = Drive(watcher), RobotClock(watcher)
        start_robot(processes, router, "map", record=record)
        watcher.wait_until(lambda _w: drive.odoms and drive.odoms[-1].v > 0.15, timeout_s=60.0, what="moving")
        # Read before the kill: the stand-in stamps a command with its current tick, so a clock read
        # after kill() returns may already be a tick past the liveliness stop and filter it out.
        killed_at = clock.latest
        processes.get("lyapunov").kill()
        watcher.wait_until(lambda _w: clock.latest > killed_at + 1.0, what="a second more of robot time")
        processes.get("standin").stop()
    received = json.loads(record.read_text())["commands"]
    stops = [t for t, v, omega in received if v == 0.0 and omega == 0.0 and t >= killed_at]
    assert stops, "no stop after the kill"
    delay = stops[0] - killed_at
    assert delay <= 0.5, f"the first stop came {delay:.2f} s (robot clock) after the kill"
    moving_after = [t for t, v, _ in received if t > stops[0] and v != 0.0]
    assert moving_after == [], "a command moved the robot after the stop"
    with capsys.disabled():
        print(f"\n[stand-in, lyapunov kill -9] a zero command {delay:.3f} s (robot clock) after the kill")


def garbage(rng):
    from apfnav.services.ros2_bridge import wire

    good_attachment = wire.Attachment(1, 0, b"\x00" * 16).encode()
    return [
        (rng.randbytes(rng.randint(0, 300)), None),  # no attachment
        (rng.randbytes(rng.randint(0, 300)), good_attachment),  # bad CDR
        (b"\x00\x01\x00\x00" + rng.randbytes(40), good_attachment),  # header, then garbage
        (b"\x00\x01\x00\x00", rng.randbytes(33)),  # random attachment
        (b"\x00\x01\x00\x00", good_attachment[:20]),  # short attachment
    ]


def test_ten_thousand_garbage_samples_on_the_ros_keys_change_nothing(router, processes, capsys):
    from apfnav.services.ros2_bridge import mapping, wire

    keys = [wire.data_key(0, "odom", mapping.ODOMETRY), wire.data_key(0, "scan", mapping.LASER_SCAN)]
    scenario = load_scenario(SCENARIO)
    with GraphWatcher.open(router) as watcher:
        drive = Drive(watcher)
        start_robot(processes, router, "map")
        watcher.wait_until(lambda w: "ros2_bridge" in w.alive, what="the bridge up")
        rng = random.Random(3)
        # Blocking, so that every garbage sample reaches the bridge and the count can be exact.
        block = zenoh.CongestionControl.BLOCK
        publishers = [watcher.transport.session.declare_publisher(k, congestion_control=block) for k in keys]
        sent = 0
        while sent < 10_000:
            for payload, attachment in garbage(rng):
                publishers[sent % 2].put(payload, attachment=attachment)
                sent += 1
        watcher.wait_until(drive.reached, timeout_s=90.0, what="the goal reached despite the garbage")
        rejected = watcher.wait_until(
            lambda w: (
                "ros2_bridge" in w.status
                and w.status["ros2_bridge"].rejected >= 10_000
                and w.status["ros2_bridge"].rejected
            ),
            timeout_s=10.0,
            what="the bridge counting every garbage sample",
        )
        final = drive.odoms[-1]
    assert math.hypot(final.x - scenario.goal.x, final.y - scenario.goal.y) <= 0.05
    assert processes.get("ros2").exited() is None
    with capsys.disabled():
        print(f"\n[stand-in, garbage] {sent} bad samples on the ROS keys, {rejected} rejected, goal reached")
