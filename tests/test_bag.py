"""Bags without Zenoh: the writer's layout read back by independent readers, the reader's errors, recovery,
the recorder shell on the loopback bus, and the replay's pure parts (schedule, answer check)."""

import json
import math
import os
import time

import msgspec
import numpy as np
import pytest

from apfnav.common.codec import codec_for_key, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, LaserScan, Odometry, Status, Twist
from apfnav.common.scenario import load_scenario
from apfnav.common.service import ServiceShell
from apfnav.common.transport import LoopbackBus

bag = pytest.importorskip("apfnav.common.bag", reason="the bag extra (pip install 'apfnav[bag]')")
jsonschema = pytest.importorskip("jsonschema", reason="the test extra (pip install 'apfnav[test]')")
mcap_ros2 = pytest.importorskip("mcap_ros2.decoder", reason="the test extra (pip install 'apfnav[test]')")
from mcap.reader import make_reader  # noqa: E402 - after the extra's skip

KEYS = Keys()
SCAN = LaserScan(0.0, 0.0, 6.2, 0.1, 0.12, 3.5, [1.0 + 0.01 * i for i in range(63)])


def step_messages(steps: int = 30):
    """(key, message) as a lockstep run puts them: scan every 10 steps before odom, then the answers."""
    out = [(KEYS.obstacles, load_scenario("paper_obstacle").obstacle_map())]
    for k in range(steps):
        t = round(k * 0.02, 10)
        if k % 10 == 0:
            out.append((KEYS.scan, msgspec.structs.replace(SCAN, stamp=t)))
        out.append((KEYS.odom, Odometry(t, 1.0 + 0.01 * k, 1.0, 0.5, 0.2, 0.1)))
        out.append((KEYS.desired_pose, DesiredPose(t, 1.1 + 0.01 * k, 1.05, 0.6)))
        out.append((KEYS.cmd_vel, Twist(t, 0.2, 0.3)))
    out.append((KEYS.status("sim"), Status("sim", "running")))
    return out


def write_bag(path, messages, families=bag.CHANNEL_FAMILIES, garbage=0):
    writer = bag.BagWriter(path, "robot", families, scenario_toml=b'name = "x"\n')
    for i, (key, message) in enumerate(messages):
        writer.write(key, encode(message), 1_000_000_000 + i * 1_000_000)
    for i in range(garbage):
        writer.write(KEYS.odom, b"\xc1not msgpack", 2_000_000_000 + i)
    writer.close()
    return writer


def test_a_bag_reads_back_byte_for_byte_with_its_facts(tmp_path):
    messages = step_messages()
    writer = write_bag(tmp_path / "run.mcap", messages, garbage=2)
    read = bag.read_bag(tmp_path / "run.mcap")
    assert [(m.key, m.payload) for m in list(read.messages())[: len(messages)]] == [(k, encode(m)) for k, m in messages]
    assert writer.written == len(messages) + 2 and writer.undecodable == 2
    assert read.namespace == "robot" and read.scenario_toml == b'name = "x"\n' and not read.truncated
    counts = read.channel_counts
    assert counts["robot/odom"] == 32 and counts["json/robot/odom"] == 30  # garbage: exact channel only
    assert counts["/odom"] == counts["/tf"] == counts["/cmd_vel"] == 30 and counts["/scan"] == 3
    odom = list(read.messages())[2]
    assert odom.key == "robot/odom" and odom.publish_time_ns == 0  # the sim stamp, 0 s
    assert list(read.messages())[5].publish_time_ns == 20_000_000  # odom of step 1: 0.02 s of sim time


def test_json_channels_validate_against_their_schemas(tmp_path):
    write_bag(tmp_path / "run.mcap", step_messages(5))
    seen = set()
    with open(tmp_path / "run.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "json":
                continue
            assert schema.encoding == "jsonschema" and channel.topic.startswith("json/")
            value = json.loads(message.data)
            jsonschema.validate(value, json.loads(schema.data))
            with pytest.raises(jsonschema.ValidationError):  # the schema has teeth: a wrong type fails it
                jsonschema.validate({**value, "type": "Nonsense"}, json.loads(schema.data))
            seen.add(schema.name)
    assert seen == {
        "apfnav.ObstacleMap",
        "apfnav.LaserScan",
        "apfnav.Odometry",
        "apfnav.DesiredPose",
        "apfnav.Twist",
        "apfnav.Status",
    }


def test_ros2_channels_decode_with_mcap_ros2_support(tmp_path):
    write_bag(tmp_path / "run.mcap", step_messages(12))
    decoded = {}
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[mcap_ros2.DecoderFactory()])
        for schema, channel, _message, ros in reader.iter_decoded_messages(topics=["/odom", "/scan", "/cmd_vel"]):
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert "offered_qos_profiles" in channel.metadata and channel.metadata["topic_type_hash"].startswith(
                "RIHS01_"
            )
            decoded.setdefault(channel.topic, []).append((schema.name, ros))
    name, odom = decoded["/odom"][3]
    assert (
        name == "nav_msgs/msg/Odometry" and odom.header.frame_id == "odom" and odom.child_frame_id == "base_footprint"
    )
    assert odom.pose.pose.position.x == pytest.approx(1.03) and odom.header.stamp.nanosec == 60_000_000
    assert 2 * math.atan2(odom.pose.pose.orientation.z, odom.pose.pose.orientation.w) == pytest.approx(0.5)
    name, scan = decoded["/scan"][1]
    assert name == "sensor_msgs/msg/LaserScan" and len(scan.ranges) == 63 and scan.ranges[0] == pytest.approx(1.0)
    name, command = decoded["/cmd_vel"][0]
    assert name == "geometry_msgs/msg/TwistStamped" and command.twist.linear.x == pytest.approx(0.2)
    assert command.twist.angular.z == pytest.approx(0.3) and len(decoded["/cmd_vel"]) == 12


def test_a_ros2_only_bag_is_a_rosbag2_bag_for_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader

    write_bag(tmp_path / "ros.mcap", step_messages(10), families=("ros2",))
    with AnyReader([tmp_path / "ros.mcap"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {
            "/odom": "nav_msgs/msg/Odometry",
            "/tf": "tf2_msgs/msg/TFMessage",
            "/scan": "sensor_msgs/msg/LaserScan",
            "/cmd_vel": "geometry_msgs/msg/TwistStamped",
        }
        odoms = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/odom"]
    assert [round(o.pose.pose.position.x, 6) for o in odoms] == [round(1.0 + 0.01 * k, 6) for k in range(10)]
    assert list(bag.read_bag(tmp_path / "ros.mcap").messages()) == []  # nothing for replay: no exact channels


def test_a_long_bag_is_read_back_a_chunk_at_a_time_in_log_time_order(tmp_path):
    """100,000 samples of 512 B (a 30-minute run's odometry is 90,000): reading them all back holds a small
    part of that, and the order is a stable sort by arrival, though the file has some out of order."""
    import tracemalloc

    writer = bag.BagWriter(tmp_path / "long.mcap", "robot", ("exact",))
    rng = np.random.default_rng(1)
    jitter = rng.integers(0, 3_000_000, 100_000)  # arrivals a few ms out of the file's order, as threads do
    for i in range(100_000):
        writer.write("robot/blob", i.to_bytes(4, "big") + bytes(508), 1_000_000_000 + i * 1_000_000 + int(jitter[i]))
    writer.close()
    read = bag.read_bag(tmp_path / "long.mcap")
    assert read.count == 100_000 and read.keys() == ["robot/blob"]
    tracemalloc.start()
    previous, seen = (0, -1), 0
    for message in read.messages():
        order = (message.log_time_ns, int.from_bytes(message.payload[:4], "big"))
        assert order > previous  # log time, then (a tie) the file's order
        previous, seen = order, seen + 1
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert seen == 100_000 and peak < 0.3 * 100_000 * 512  # the whole would be 51 MB; a buffer is held


def test_a_sample_too_far_from_its_place_is_a_clear_error_not_a_wrong_order():
    assert list(bag.in_order([3, 1, 2, 5, 4], key=lambda x: x, limit=2)) == [1, 2, 3, 4, 5]
    with pytest.raises(bag.BagError, match="more than 2 samples from its place"):
        list(bag.in_order([5, 6, 7, 8, 1], key=lambda x: x, limit=2))


def test_a_truncated_bag_is_refused_clearly_and_recovered_up_to_its_last_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    writer = bag.BagWriter(path, "robot")  # 256 KiB chunks: only flush() closes one here
    for i, (key, message) in enumerate(step_messages(200)):
        writer.write(key, encode(message), 1_000_000_000 + i)
    writer.flush()
    flushed = path.stat().st_size
    for i, (key, message) in enumerate(step_messages(5)):
        writer.write(key, encode(message), 2_000_000_000 + i)
    writer.abandon()  # as after kill -9: no footer, the last chunk never closed
    with pytest.raises(bag.BagError, match="ends before its footer.*apfnav recover"):
        bag.read_bag(path)
    partial = bag.read_bag(path, allow_truncated=True)
    flushed_count = 1 + 200 * 3 + 20 + 1  # map, 200 x (odom, desired, cmd), 20 scans, a status
    assert (
        partial.truncated and partial.count == len(list(partial.messages())) == flushed_count
    )  # the unflushed 5 steps are lost
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: flushed // 2])  # cut in the middle of a chunk
    assert bag.read_bag(cut, allow_truncated=True).count < flushed_count
    assert bag.recover(path, tmp_path / "fixed.mcap") == flushed_count
    fixed = bag.read_bag(tmp_path / "fixed.mcap")
    assert not fixed.truncated and [m.payload for m in fixed.messages()] == [m.payload for m in partial.messages()]
    assert fixed.channel_counts["/odom"] == 200 and fixed.scenario_toml is None


def test_a_file_that_is_not_mcap_is_refused_with_one_clear_error(tmp_path):
    (tmp_path / "notes.mcap").write_text("hello\n")
    with pytest.raises(bag.BagError, match="not an MCAP file"):
        bag.read_bag(tmp_path / "notes.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(bag.BagError, match="not an MCAP file"):
        bag.read_bag(tmp_path / "empty.mcap")
    with pytest.raises(bag.BagError, match="cannot read"):
        bag.read_bag(tmp_path / "missing.mcap")


def test_a_full_disk_is_an_oserror_of_write_not_a_crash(tmp_path):
    with pytest.raises(ValueError, match="choose from"):
        bag.BagWriter(tmp_path / "x.mcap", "robot", ("exact", "protobuf"))
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this machine")
    writer = bag.BagWriter("/dev/full", "robot", ("exact",), chunk_size=1024)
    with pytest.raises(OSError):
        for i in range(100_000):
            writer.write(KEYS.odom, encode(Odometry(i * 0.02, 0.0, 0.0, 0.0)), i)
            writer.flush()
    writer.abandon()


def test_the_recorder_shell_records_a_loopback_bus_and_fetches_a_map_put_before_it_joined(tmp_path):
    from apfnav.services.recorder.service import Recorder

    loop = LoopbackBus()
    sim = ServiceShell("sim", loop.endpoint(), KEYS)
    sim.serve(KEYS.obstacles, load_scenario("paper_obstacle").obstacle_map())  # before the recorder exists
    shell = ServiceShell("recorder", loop.endpoint(), KEYS)
    writer = bag.BagWriter(tmp_path / "r.mcap", "robot", ("exact",))
    recorder = Recorder(shell, writer, ["robot/**"], ["robot/status/**"])
    odom = sim.publisher(KEYS.odom)
    for k in range(5):
        odom.put(Odometry(k * 0.02, 0.0, 0.0, 0.0))
    sim.publisher(KEYS.status("sim")).put(Status("sim", "running"))  # excluded
    deadline = time.monotonic() + 5
    while writer.written < 6 and time.monotonic() < deadline:
        time.sleep(0.01)
    shell.stop_event.set()
    recorder.close()
    read = bag.read_bag(tmp_path / "r.mcap")
    assert read.keys() == ["robot/obstacles", "robot/odom"]
    assert [m.key for m in read.messages()].count("robot/odom") == 5
    obstacles = next(m for m in read.messages() if m.key == "robot/obstacles")
    assert obstacles.payload == encode(load_scenario("paper_obstacle").obstacle_map())


def test_select_remap_and_the_codec_of_each_key():
    messages = [bag.BagMessage(k, b"", i, i) for i, k in enumerate(["robot/odom", "robot/status/sim", "robot/cmd_vel"])]
    assert [m.key for m in bag.select(messages, [], ["robot/status/*"])] == ["robot/odom", "robot/cmd_vel"]
    assert [m.key for m in bag.select(messages, ["robot/odom"], [])] == ["robot/odom"]
    assert bag.remap("robot/odom", "robot", "fleet/r1") == "fleet/r1/odom"
    assert bag.remap("other/odom", "robot", "fleet/r1") == "other/odom"
    assert codec_for_key("robot", "robot/status/apf").message_type is Status
    assert codec_for_key("robot", "robot/odom").message_type is Odometry
    assert codec_for_key("robot", "robot/status/a/b") is None and codec_for_key("robot", "elsewhere/odom") is None


def test_the_replay_schedule_scales_skips_and_runs_flat_out():
    from apfnav.tools.replay import schedule

    messages = [bag.BagMessage("robot/odom", b"", 1_000_000_000 + k * 20_000_000, 0) for k in range(6)]
    assert [round(t, 6) for t, _ in schedule(messages, 2.0)] == [0.0, 0.01, 0.02, 0.03, 0.04, 0.05]
    assert [round(t, 6) for t, _ in schedule(messages, 1.0, start_offset_s=0.05)] == [0.01, 0.03, 0.05]
    assert [t for t, _ in schedule(messages, 0.0)] == [0.0] * 6
    assert list(schedule([], 1.0)) == []


def test_the_answer_check_finds_the_first_difference_and_says_what_it_is(tmp_path):
    from apfnav.tools.replay import AnswerCheck

    write_bag(tmp_path / "run.mcap", step_messages(3))
    check = AnswerCheck(bag.read_bag(tmp_path / "run.mcap"))
    assert check.answered(0.02) and not check.answered(0.5)
    assert check.compare(1, 0.02, "cmd_vel", encode(Twist(0.02, 0.2, 0.3))) is None
    difference = check.compare(1, 0.02, "cmd_vel", encode(Twist(0.02, 0.2, 0.31, d=1.25)))
    # Only the fields that differ, a row each, their columns aligned under the header.
    assert str(difference).splitlines() == [
        "first difference at step 1 (t=0.02 s) on cmd_vel",
        "  field  recorded  replayed",
        "  omega  0.3       0.31",
        "  d      0.0       1.25",
    ]
    missing = check.compare(1, 0.02, "desired_pose", None)
    assert missing.replayed == "nothing" and missing.rows()[0][0] == "message" and missing.rows()[0][2] == "nothing"


def test_the_answer_check_skips_the_holds_given_while_the_planner_was_not_up(tmp_path):
    from apfnav.tools.replay import AnswerCheck

    messages = step_messages(3)
    at = next(i for i, (key, _) in enumerate(messages) if key == KEYS.odom)
    held = [
        (KEYS.cmd_vel, Twist(0.0, 0.0, 0.0, state="holding")),
        (KEYS.cmd_vel, Twist(0.0, 0.0, 0.0, state="waiting")),
    ]
    write_bag(tmp_path / "run.mcap", messages[: at + 1] + held + messages[at + 1 :])
    check = AnswerCheck(bag.read_bag(tmp_path / "run.mcap"))
    assert check.compare(0, 0.0, "cmd_vel", encode(Twist(0.0, 0.2, 0.3))) is None  # the real answer to odom 0
