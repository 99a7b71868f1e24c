"""Bags end to end: ``apfnav run --bag``, ``apfnav record`` beside a run, replay (timed and lockstep
regression), recovery after ``kill -9``, a full disk, and the bag read by ``report`` and ``bridge --from``."""

import json
import os
import signal
import statistics
import subprocess
import sys
import time

import msgspec
import pytest

from apfnav.common.codec import ODOMETRY
from apfnav.common.processes import ProcessGroup, apfnav_argv
from apfnav.tools.launch import start_router
from tests.integration.conftest import GraphWatcher, run_launcher

pytestmark = pytest.mark.integration
bag = pytest.importorskip("apfnav.common.bag", reason="the bag extra (pip install 'apfnav[bag]')")
jsonschema = pytest.importorskip("jsonschema", reason="the test extra (pip install 'apfnav[test]')")
from mcap.reader import make_reader  # noqa: E402 - after the extra's skip

QUIET = os.environ | {"APFNAV_LOG": "WARNING"}


def apfnav(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "apfnav", *args], env=QUIET, capture_output=True, text=True, timeout=timeout_s
    )


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    """``apfnav run paper_obstacle --lockstep --bag``: (the bag, the run's summary)."""
    path = tmp_path_factory.mktemp("bag") / "paper_obstacle.mcap"
    rc, summary, stderr = run_launcher(QUIET, "paper_obstacle", "--lockstep", "--bag", str(path))
    assert rc == 0, stderr[-2000:]
    return path, summary


@pytest.fixture(scope="module")
def realtime_bags(tmp_path_factory):
    """A run at real time x2 recorded twice: one recorder stopped by SIGTERM, one killed with SIGKILL
    once the run is over and a flush has passed. (finished bag, killed bag, summary).

    The sim's odometry publisher drops on a congested link (a late odometry is worth less than the
    next), so a recorder that stalls while the run starts misses a sample, which the comparison of the
    two bags below would call a loss by recover. Twice in CI one recorder missed one sample in the
    run's first 0.3 s: its first odometry built rosbags' types for ~0.1 s of a core. The writer now
    does that before the recorder announces itself (``RosChannels._warm_up``), and the run goes at x2.
    """
    folder = tmp_path_factory.mktemp("realtime")
    finished, killed = folder / "finished.mcap", folder / "killed.mcap"
    with ProcessGroup(env=QUIET) as group:
        router = start_router(group).endpoint
        with GraphWatcher.open(router) as watcher:
            for name, path in (("finished", finished), ("killed", killed)):
                group.start(
                    name, apfnav_argv("record", str(path), "paper_no_obstacle", "--connect", router)
                )
            watcher.wait_until(lambda w: "recorder" in w.alive, what="the recorders up")
            time.sleep(1.0)  # both recorders' subscriptions routed (the run's sim waits for one of them only)
            rc, summary, stderr = run_launcher(
                QUIET, "paper_no_obstacle", "--speed", "2", "--connect", router, "--wait-for", "recorder"
            )
            assert rc == 0, stderr[-2000:]
            time.sleep(2.5)  # a status sample after the run makes each recorder flush its last chunk
            group.get("killed").popen.send_signal(signal.SIGKILL)
            group.get("finished").stop(timeout_s=30.0)
            assert group.get("finished").exited() == 143  # stopped by SIGTERM (128 + 15), not killed
    return finished, killed, summary


def replay_onto_a_recorder(bag_path, replayed_path, *replay_args):
    """``apfnav replay`` of ``bag_path`` onto the namespace ``replayed`` of a fresh router, where a recorder
    writes ``replayed_path``."""
    with ProcessGroup(env=QUIET) as group:
        router = start_router(group).endpoint
        with GraphWatcher.open(router, namespace="replayed") as watcher:
            group.start("rec", apfnav_argv("record", str(replayed_path), "--ns", "replayed", "--connect", router))
            watcher.wait_until(lambda w: "recorder" in w.alive, what="the recorder up")
            time.sleep(1.0)
            done = apfnav("replay", str(bag_path), "--ns", "replayed", *replay_args, "--connect", router)
            assert done.returncode == 0, done.stderr
            time.sleep(1.0)
        group.get("rec").stop(timeout_s=30.0)


def odometry_stamps(messages):
    return [ODOMETRY.decode(m.payload).stamp for m in messages if m.key == "robot/odom"]


def test_a_lockstep_run_recorded_with_bag_has_every_step_on_every_channel(lockstep_bag, capsys):
    path, summary = lockstep_bag
    read = bag.read_bag(path)
    counts = read.channel_counts
    stamps = odometry_stamps(read.messages())
    assert len(set(stamps)) == summary.steps + 1 and stamps[0] == 0.0  # step 0 on, every step
    assert max(stamps) == pytest.approx(summary.sim_time_s)
    for key in ("robot/odom", "robot/desired_pose", "robot/cmd_vel"):
        assert counts[key] == counts[f"json/{key}"] >= summary.steps + 1
    assert counts["/odom"] == counts["/tf"] == counts["robot/odom"] and counts["/cmd_vel"] == counts["robot/cmd_vel"]
    assert counts["/scan"] == counts["robot/scan"] >= summary.steps // 10 and counts["robot/run/summary"] == 1
    assert read.scenario_toml is not None and b"paper_obstacle" in read.scenario_toml
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    decoded = {"/odom": [], "/scan": [], "/cmd_vel": []}
    validators = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic in decoded:
                decoded[channel.topic].append(store.deserialize_cdr(message.data, schema.name))
            elif channel.message_encoding == "json":
                if schema.id not in validators:
                    validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
                validators[schema.id].validate(json.loads(message.data))
    last = decoded["/odom"][-1]
    assert (last.pose.pose.position.x, last.pose.pose.position.y) == pytest.approx((summary.final_x, summary.final_y))
    assert {type(m).__name__ for m in decoded["/scan"]} == {"sensor_msgs__msg__LaserScan"}
    assert max(abs(c.twist.linear.x) for c in decoded["/cmd_vel"]) <= 0.26 + 1e-9
    with capsys.disabled():
        table = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        print(f"\n[bag] {summary.steps} steps, {path.stat().st_size} bytes; messages per channel: {table}")


def test_regression_replay_is_identical_and_a_changed_gain_names_the_first_differing_step(lockstep_bag, capsys):
    path, summary = lockstep_bag
    same = apfnav("replay", str(path), "--lockstep")
    assert same.returncode == 0, same.stderr[-2000:]
    verdict = same.stdout.strip().splitlines()[-1]  # after the line of the router replay starts
    assert verdict.endswith("desired poses and commands identical to the recording")
    steps = int(verdict.split("apfnav replay: ")[1].split(" steps")[0])
    assert steps >= summary.steps + 1
    changed = apfnav("replay", str(path), "--lockstep", "--k-rep", "0.4")
    assert changed.returncode == 1, changed.stderr[-2000:]
    lines = changed.stdout.strip().splitlines()
    at = next(i for i, text in enumerate(lines) if text.startswith("apfnav replay: first difference at step "))
    line, table = lines[at], lines[at + 1 :]
    assert " on desired_pose, " in line and line.endswith(" steps identical before it"), line
    step = int(line.split("at step ")[1].split(" ")[0])
    assert 0 < step < steps
    # Only the fields that differ, one row each, aligned under the header: the stamp is the same.
    assert table[0].split() == ["field", "recorded", "replayed"] and len(table) >= 2
    fields = [row.split()[0] for row in table[1:]]
    from apfnav.common.messages import DesiredPose

    assert "stamp" not in fields and set(fields) <= {f.name for f in msgspec.structs.fields(DesiredPose)}, table
    assert all(row.split()[1] != row.split()[2] for row in table[1:])
    assert len({row.index(row.split()[1], len(row.split()[0])) for row in table}) == 1  # one column start
    with capsys.disabled():
        print("\n[replay --lockstep] " + verdict + "\n[replay --lockstep --k-rep 0.4] " + "\n".join(lines[at:]))


@pytest.mark.slow
def test_report_and_the_rerun_bridge_read_a_bag(lockstep_bag, tmp_path):
    pytest.importorskip("rerun", reason="the viewer extra (pip install 'apfnav[viewer]')")
    from apfnav.tools.report import read_recording

    path, _ = lockstep_bag
    report = apfnav("report", str(path), "--out", str(tmp_path / "figures"))
    assert report.returncode == 0, report.stderr
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == [
        "errors.png",
        "trajectory.png",
        "velocities.png",
    ]
    bridged = apfnav("bridge", "--from", str(path), "--save", str(tmp_path / "bag.rrd"))
    assert bridged.returncode == 0, bridged.stderr
    recording = read_recording(tmp_path / "bag.rrd")
    times, positions = recording.positions["world/robot"]
    odoms = [ODOMETRY.decode(m.payload) for m in bag.read_bag(path).messages() if m.key == "robot/odom"]
    assert len(times) == len(odoms)  # one row per odometry sample, as from the live bus
    assert positions[-1] == pytest.approx([odoms[-1].x, odoms[-1].y])


@pytest.mark.slow
def test_after_kill_9_the_bag_is_refused_clearly_and_recovered_up_to_its_last_chunk(realtime_bags, tmp_path, capsys):
    finished, killed, summary = realtime_bags
    with pytest.raises(bag.BagError, match="ends before its footer"):
        bag.read_bag(killed)
    refused = apfnav("replay", str(killed))
    assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0 and "apfnav recover" in refused.stderr
    fixed = tmp_path / "fixed.mcap"
    recovered = apfnav("recover", str(killed), str(fixed))
    assert recovered.returncode == 0, recovered.stderr
    stamps = odometry_stamps(bag.read_bag(fixed).messages())
    assert stamps == odometry_stamps(bag.read_bag(finished).messages())  # nothing of the run lost
    assert stamps[-1] == pytest.approx(summary.sim_time_s)
    with capsys.disabled():
        print(f"\n[kill -9] {recovered.stderr.strip()}; {len(stamps)} odometry samples, the last at {stamps[-1]} s")


@pytest.mark.slow
def test_replay_at_rate_2_keeps_the_recorded_timing(realtime_bags, tmp_path, capsys):
    finished, _, _ = realtime_bags
    replayed_path = tmp_path / "replayed.mcap"
    replay_onto_a_recorder(finished, replayed_path, "--speed", "2", "--keys", "robot/odom")
    recorded = [m for m in bag.read_bag(finished).messages() if m.key == "robot/odom"]
    replayed = [m for m in bag.read_bag(replayed_path).messages() if m.key == "replayed/odom"]
    assert [m.payload for m in replayed] == [m.payload for m in recorded]  # every sample, in order, unchanged
    errors_ms = [
        abs((b.log_time_ns - a.log_time_ns) * 2 - (d.log_time_ns - c.log_time_ns)) / 2 / 1e6
        for a, b, c, d in zip(replayed, replayed[1:], recorded, recorded[1:], strict=False)
    ]
    errors_ms.sort()
    p50, p99 = statistics.median(errors_ms), errors_ms[int(0.99 * (len(errors_ms) - 1))]
    with capsys.disabled():
        print(
            f"\n[replay --speed 2] {len(replayed)} samples; inter-arrival error vs recorded / 2: "
            f"p50 {p50:.3f} ms, p99 {p99:.3f} ms"
        )


def test_bad_files_are_one_line_errors(tmp_path):
    (tmp_path / "notes.mcap").write_text("not a bag\n")
    writer = bag.BagWriter(tmp_path / "cut.mcap", "robot", ("exact",))
    writer.abandon()
    for args in (
        ("replay", str(tmp_path / "notes.mcap")),
        ("report", str(tmp_path / "notes.mcap"), "--out", str(tmp_path)),
        ("bridge", "--from", str(tmp_path / "notes.mcap"), "--save", str(tmp_path / "x.rrd")),
        ("replay", str(tmp_path / "cut.mcap")),
        ("recover", str(tmp_path / "notes.mcap"), str(tmp_path / "y.mcap")),
    ):
        done = apfnav(*args)
        assert done.returncode == 2, (args, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1, (args, done.stderr)
        assert "not an MCAP file" in done.stderr or "ends before its footer" in done.stderr, (args, done.stderr)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (a device that is always full)")
def test_a_full_disk_stops_the_recorder_with_one_clear_error_and_the_run_goes_on(env, router):
    recorder = subprocess.Popen(
        [sys.executable, "-m", "apfnav", "record", "/dev/full", "--connect", router],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        rc, summary, stderr = run_launcher(env, "paper_no_obstacle", "--lockstep", "--connect", router)
        assert rc == 0 and summary.outcome == "reached", stderr[-2000:]
        _, errors = recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 1
    last = errors.strip().splitlines()[-1]
    assert last.startswith("apfnav record: recording stopped after ") and "No space left on device" in last, errors


@pytest.mark.slow
def test_rerun_s_own_mcap_import_decodes_the_ros2_channels(lockstep_bag, tmp_path):
    pytest.importorskip("rerun", reason="the viewer extra (pip install 'apfnav[viewer]')")
    import rerun as rr

    from apfnav.services.rerun_bridge.service import rerun_executable

    path, _ = lockstep_bag
    done = subprocess.run(
        [rerun_executable(), "mcap", "convert", str(path), "-o", str(tmp_path / "rerun.rrd")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    columns, rows = {}, {}
    for chunk in rr.chunk.RrdReader(str(tmp_path / "rerun.rrd")).stream():
        columns.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    odometry = bag.read_bag(path).channel_counts["/odom"]
    assert {"Transform3D:translation", "Transform3D:quaternion"} <= columns["/tf"]  # tf as Rerun transforms
    assert "nav_msgs.msg.Odometry:message" in columns["/odom"]
    assert "sensor_msgs.msg.LaserScan:message" in columns["/scan"]
    assert "geometry_msgs.msg.TwistStamped:message" in columns["/cmd_vel"]
    assert rows["/tf"] >= odometry and rows["/odom"] >= odometry


@pytest.mark.slow
def test_a_fleet_recorded_with_bag_has_every_robot_s_channels_and_replays_onto_another_namespace(tmp_path, capsys):
    path, replayed_path = tmp_path / "fleet.mcap", tmp_path / "replayed.mcap"
    rc, summary, stderr = run_launcher(QUIET, "fleet_swap2", "--lockstep", "--bag", str(path))
    assert rc == 0, stderr[-2000:]
    read = bag.read_bag(path)
    counts = read.channel_counts
    assert read.namespace == "fleet" and b"fleet_swap2" in read.scenario_toml
    for name, robot in summary.robots.items():
        stamps = [ODOMETRY.decode(m.payload).stamp for m in read.messages() if m.key == f"fleet/{name}/odom"]
        assert len(set(stamps)) == robot.steps + 1 and stamps[0] == 0.0  # every step of every robot
        assert counts[f"/{name}/odom"] == counts[f"/{name}/tf"] == counts[f"fleet/{name}/odom"]  # ROS: /r1/odom
        assert counts[f"fleet/{name}/obstacles"] == 1 and counts[f"fleet/{name}/run/summary"] == 1
    assert counts["fleet/run/summary"] == 1
    replay_onto_a_recorder(path, replayed_path, "--speed", "0", "--keys", "fleet/*/odom")
    replayed = list(bag.read_bag(replayed_path).messages())
    for name in summary.robots:
        recorded = [m.payload for m in read.messages() if m.key == f"fleet/{name}/odom"]
        assert [m.payload for m in replayed if m.key == f"replayed/{name}/odom"] == recorded
    refused = apfnav("replay", str(path), "--lockstep")  # the regression replay runs one robot: said in a line
    assert refused.returncode == 2 and "this bag is a fleet's (2 robots)" in refused.stderr
    assert refused.stderr.strip().count("\n") == 0
    pytest.importorskip("rerun", reason="the viewer extra (pip install 'apfnav[viewer]')")
    from apfnav.tools.report import read_recording

    bridged = apfnav("bridge", "--from", str(path), "--save", str(tmp_path / "fleet.rrd"))
    assert bridged.returncode == 0, bridged.stderr
    recording = read_recording(tmp_path / "fleet.rrd")
    for name, robot in summary.robots.items():  # each robot under its own name, as from the live bus
        _, positions = recording.positions[f"world/robots/{name}/robot"]
        assert positions[-1] == pytest.approx([robot.final_x, robot.final_y])
    with capsys.disabled():
        print(f"\n[fleet bag] {summary.steps} steps, {path.stat().st_size} bytes, {len(counts)} channels; replayed")
