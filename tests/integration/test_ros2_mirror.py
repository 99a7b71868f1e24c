"""``apfnav ros2 --role mirror`` seen by a ROS 2 subscriber written from docs/ros2-wire.md alone.

The subscriber below uses none of the bridge's code: its keys are the document's strings,
its attachment and CDR decoding are done by hand with ``struct``, and the GIDs are
recomputed from the liveliness tokens with the document's recipe.
"""

import math
import struct
import threading

import pytest

from apfnav.common.processes import apfnav_argv
from tests.integration.conftest import GraphWatcher, run_launcher

pytestmark = [pytest.mark.integration, pytest.mark.slow]
xxhash = pytest.importorskip("xxhash", reason="the ros2 extra (pip install 'apfnav[ros2]')")

KEYS = {
    "odom": "0/odom/nav_msgs::msg::dds_::Odometry_/"
    "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "scan": "0/scan/sensor_msgs::msg::dds_::LaserScan_/"
    "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "cmd_vel": "0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/"
    "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
}


class Cdr:
    """Plain little-endian CDR after the 4-byte encapsulation header, aligned from just after it."""

    def __init__(self, payload: bytes):
        assert payload[:4] == b"\x00\x01\x00\x00", payload[:4]
        self.body, self.at = payload[4:], 0

    def read(self, fmt: str, size: int):
        self.at += -self.at % size
        values = struct.unpack_from("<" + fmt, self.body, self.at)
        self.at += struct.calcsize("<" + fmt)
        return values

    def string(self) -> str:
        (length,) = self.read("I", 4)
        text = self.body[self.at : self.at + length - 1].decode()
        self.at += length
        return text

    def header(self) -> tuple[float, str]:
        sec, nanosec = self.read("iI", 4)
        return sec + nanosec * 1e-9, self.string()


def decode_odometry(payload: bytes) -> dict:
    cdr = Cdr(payload)
    stamp, frame = cdr.header()
    child = cdr.string()
    x, y, _z, qx, qy, qz, qw = cdr.read("7d", 8)
    cdr.read("36d", 8)  # pose covariance
    v, _vy, _vz, _wx, _wy, omega = cdr.read("6d", 8)
    return {
        "stamp": stamp,
        "frame": frame,
        "child": child,
        "x": x,
        "y": y,
        "theta": 2 * math.atan2(qz, qw),
        "v": v,
        "omega": omega,
    }


def decode_twist_stamped(payload: bytes) -> dict:
    cdr = Cdr(payload)
    stamp, frame = cdr.header()
    v, _, _, _, _, omega = cdr.read("6d", 8)
    return {"stamp": stamp, "frame": frame, "v": v, "omega": omega}


def decode_laser_scan(payload: bytes) -> dict:
    cdr = Cdr(payload)
    stamp, frame = cdr.header()
    angle_min, angle_max, increment, _, _, range_min, range_max = cdr.read("7f", 4)
    (count,) = cdr.read("I", 4)
    ranges = cdr.read(f"{count}f", 4)
    return {"stamp": stamp, "frame": frame, "increment": increment, "ranges": ranges, "range_max": range_max}


class RosSideSubscriber:
    """Every sample on the three topics with its attachment, and every apfnav_bridge liveliness token."""

    def __init__(self, session):
        self.samples = {name: [] for name in KEYS}
        self.tokens: set[str] = set()
        self._lock = threading.Lock()
        for name, key in KEYS.items():
            session.declare_subscriber(key, lambda s, name=name: self._on_sample(name, s))
        session.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True)

    def _on_sample(self, name, sample):
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._lock:
            self.samples[name].append((sample.payload.to_bytes(), attachment))

    def _on_token(self, sample):
        with self._lock:
            self.tokens.add(str(sample.key_expr))

    def snapshot(self):
        with self._lock:
            return {name: list(samples) for name, samples in self.samples.items()}, set(self.tokens)


def test_the_mirror_shows_a_run_to_a_ros2_subscriber_with_rmw_zenohs_wire(env, router, processes, capsys):
    # A client session, as a ROS node behind a router: its samples take one path from the start (a peer's
    # path switches from the router to a direct link once gossip has linked the peers, and a sample or
    # two in flight can be lost in the switch; that is not the wire under test).
    with GraphWatcher.open(router, mode="client") as watcher:
        ros = RosSideSubscriber(watcher.transport.session)
        processes.start("ros2", apfnav_argv("ros2", "--connect", router))
        watcher.wait_until(lambda w: "ros2_bridge" in w.alive, what="the ROS 2 bridge up")
        # Real time x4, not lockstep: the mirror blocks for room rather than drop (every sample reaches a
        # subscriber), so lockstep's thousands of samples a second would only time a Python subscriber.
        rc, summary, stderr = run_launcher(
            env, "paper_obstacle", "--speed", "4", "--connect", router, "--wait-for", "ros2_bridge"
        )
        assert rc == 0, stderr[-2000:]

        def caught_up(_w):  # the sim's last odometry (at rest, at the final pose) has come through
            samples, _ = ros.snapshot()
            if not samples["odom"]:
                return False
            last = decode_odometry(samples["odom"][-1][0])
            return last["v"] == 0.0 and last["x"] == pytest.approx(summary.final_x, abs=1e-9)

        watcher.wait_until(caught_up, timeout_s=20.0, what="the last odometry mirrored")
        samples, tokens = ros.snapshot()

    bridge_tokens = [t for t in tokens if "/apfnav_bridge" in t]
    assert any(t.split("/")[5] == "NN" and t.endswith("/apfnav_bridge") for t in bridge_tokens), bridge_tokens
    publishers = {
        key.split("/")[1]: t
        for key in KEYS.values()
        for t in bridge_tokens
        if t.split("/")[5] == "MP" and f"/%{key.split('/')[1]}/" in t and key.split("/", 2)[2] in t
    }
    assert set(publishers) == {"odom", "scan", "cmd_vel"}, bridge_tokens
    for name, received in samples.items():
        gid = xxhash.xxh3_128(publishers[name].encode()).intdigest().to_bytes(16, "little")
        sequences = []
        for _, attachment in received:
            assert attachment is not None and len(attachment) == 33
            sequence, _time_ns, gid_length = struct.unpack_from("<qqB", attachment)
            assert gid_length == 16 and attachment[17:] == gid
            sequences.append(sequence)
        assert sequences == list(range(1, len(received) + 1)), name  # from 1, no gaps, in order
    odoms = [decode_odometry(payload) for payload, _ in samples["odom"]]
    assert len(odoms) >= summary.steps and odoms[0]["frame"] == "odom" and odoms[0]["child"] == "base_footprint"
    assert odoms[-1]["x"] == pytest.approx(summary.final_x) and odoms[-1]["y"] == pytest.approx(summary.final_y)
    assert odoms[-1]["stamp"] == pytest.approx(summary.sim_time_s)
    commands = [decode_twist_stamped(payload) for payload, _ in samples["cmd_vel"]]
    assert len(commands) >= summary.steps and {c["frame"] for c in commands} == {"base_link"}
    assert max(abs(c["v"]) for c in commands) <= 0.26 + 1e-9
    scans = [decode_laser_scan(payload) for payload, _ in samples["scan"]]
    assert len(scans) >= summary.steps // 10 + 1 and scans[0]["frame"] == "base_scan"
    assert len(scans[0]["ranges"]) == 360 and scans[0]["increment"] == pytest.approx(2 * math.pi / 360)
    with capsys.disabled():
        counts = ", ".join(f"{name} seq 1..{len(received)}" for name, received in samples.items())
        print(f"\n[mirror, paper_obstacle x4] {summary.steps} steps; no gaps: {counts}; GIDs = XXH3 of the MP tokens")


def test_a_fleet_is_mirrored_robot_by_robot_each_under_its_own_ros_namespace(env, router, processes, capsys):
    robots = ("r1", "r2")
    odom_keys = {name: f"0/{name}/odom/" + KEYS["odom"].split("/", 2)[2] for name in robots}  # 0/r1/odom/<type>/<hash>
    received = {name: [] for name in robots}
    lock = threading.Lock()
    tokens: set[str] = set()
    with GraphWatcher.open(router, mode="client") as watcher:
        session = watcher.transport.session

        def on_odom(name, sample):
            with lock:
                received[name].append(sample.payload.to_bytes())

        for name, key in odom_keys.items():
            session.declare_subscriber(key, lambda s, name=name: on_odom(name, s))
        session.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: tokens.add(str(s.key_expr)), history=True)
        processes.start("ros2", apfnav_argv("ros2", "fleet_swap2", "--connect", router))
        watcher.wait_until(lambda _w: len([t for t in tokens if "/NN/" in t]) >= 2, what="both robots' nodes")
        rc, summary, stderr = run_launcher(env, "fleet_swap2", "--speed", "4", "--connect", router)
        assert rc == 0, stderr[-2000:]

        def caught_up(_w):  # each robot's last odometry (at rest at its final pose) has come through
            with lock:
                last = {name: decode_odometry(samples[-1]) if samples else None for name, samples in received.items()}
            return all(
                odom is not None and odom["v"] == 0.0 and odom["x"] == pytest.approx(summary.robots[n].final_x)
                for n, odom in last.items()
            )

        watcher.wait_until(caught_up, timeout_s=20.0, what="every robot's last odometry mirrored")
    nodes = sorted(t for t in tokens if "/NN/" in t)
    assert [t.rsplit("/", 2)[1:] for t in nodes] == [["%r1", "apfnav_bridge"], ["%r2", "apfnav_bridge"]]
    assert len({t.split("/")[3] for t in nodes}) == 2  # distinct node ids in the one session
    for name in robots:
        assert len(received[name]) >= summary.robots[name].steps and decode_odometry(received[name][0])["stamp"] == 0
    with capsys.disabled():
        print("\n[mirror, fleet_swap2 x4] " + ", ".join(f"/{n}/odom {len(received[n])} samples" for n in robots))
