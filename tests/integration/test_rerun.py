"""The Rerun bridge: a recorded run reads back complete; late joining; dying harmlessly; the web viewer."""

import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from apfnav.common.codec import TWIST
from apfnav.common.keys import Keys
from apfnav.common.messages import summary_from_json
from apfnav.common.processes import apfnav_argv
from apfnav.services.rerun_bridge.service import SUMMARY_LOGGED
from apfnav.tools.launch import start_graph
from apfnav.tools.report import read_recording
from tests.integration.conftest import GraphWatcher, run_launcher

pytestmark = pytest.mark.integration

ENTITY_PATHS = [
    "world/obstacles",
    "world/walls",
    "world/bounds",
    "world/scan",
    "world/goal",
    "world/robot",
    "world/path",
    "world/desired_pose",
    "world/forces/attractive",
    "world/forces/repulsive",
    "world/forces/net",
    "world/route",
    "world/subgoal",
    "plots/d",
    "plots/alpha",
    "plots/psi",
    "plots/lyapunov_V",
    "plots/v",
    "plots/omega",
    "plots/quality/clearance",
    "plots/quality/angular_accel",
    "plots/quality/linear_accel",
    "plots/quality/stop_turn",
    "events",
]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    import os

    from tests.integration.conftest import MARKER_ENV

    folder = tmp_path_factory.mktemp("rec")
    env = os.environ | {MARKER_ENV: "rerun-module", "APFNAV_LOG": "WARNING"}
    rc, summary, stderr = run_launcher(env, "paper_obstacle", "--lockstep", "--record", str(folder / "run.rrd"))
    assert rc == 0, stderr[-2000:]
    return folder / "run.rrd", summary


def test_a_recorded_run_has_every_entity_one_v_row_per_command_and_the_final_pose(recorded_run):
    path, summary = recorded_run
    rec = read_recording(path)
    missing = [p for p in ENTITY_PATHS if p not in rec.rows]
    assert missing == []
    # One command answers each step's odometry, plus the goal_reached answer that ended the run.
    assert rec.rows["plots/v"] == summary.steps + 1
    t_robot, xy = rec.positions["world/robot"]
    # Rerun stores 2-D positions as float32: ~5e-7 m of rounding at 4.5 m.
    assert xy[-1] == pytest.approx([summary.final_x, summary.final_y], abs=1e-6)
    assert t_robot[-1] == pytest.approx(summary.sim_time_s)
    for entity in ("world/robot", "plots/v", "world/forces/net"):
        assert rec.timelines[entity] == {"sim_time"}
    t_v, v = rec.scalars["plots/v"]
    assert np.all(np.diff(t_v) > 0) and t_v[-1] == pytest.approx(summary.sim_time_s)
    assert np.max(np.abs(v)) <= 0.26 + 1e-9
    assert len(rec.static_points["world/obstacles"][0]) == 1
    assert any("reached" in text for text in rec.texts)
    # The quality plots are the summary's metrics as they evolve (the default profile: no stop to spin).
    _, clearance = rec.scalars["plots/quality/clearance"]
    assert np.min(clearance) == pytest.approx(summary.min_clearance_m, abs=1e-6)
    assert np.max(rec.scalars["plots/quality/stop_turn"][1]) == 0.0 == summary.stop_turn_events
    # One scan every 10 steps (5 Hz at 50 Hz), from step 0 to the last.
    assert rec.rows["world/scan"] == summary.steps // 10 + 1
    assert rec.timelines["world/scan"] == {"sim_time"}


@pytest.mark.slow
def test_a_recorded_scan_mode_run_with_a_mover_shows_the_scan_and_the_mover(tmp_path, env):
    rc, summary, stderr = run_launcher(
        env, "crossing_mover", "--lockstep", "--obstacles", "scan", "--record", str(tmp_path / "run.rrd")
    )
    assert rc == 0, stderr[-2000:]
    rec = read_recording(tmp_path / "run.rrd")
    assert rec.rows["world/scan"] == summary.steps // 10 + 1
    t_mover, track = rec.positions["world/movers/0"]
    assert t_mover[-1] == pytest.approx(summary.sim_time_s)
    assert track[0] == pytest.approx([3.0, 0.3], abs=1e-5) and np.ptp(track[:, 1]) > 3.0  # it crossed the room


def test_report_writes_the_trajectory_and_both_figures(recorded_run, env, tmp_path):
    path, _ = recorded_run
    done = subprocess.run(
        apfnav_argv("report", str(path), "--out", str(tmp_path)), env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    for name in ("trajectory.png", "errors.png", "velocities.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the doomed one was SIGKILLed mid-write
def test_late_bridge_gets_the_map_and_a_dying_bridge_disturbs_nothing(router, processes, tmp_path, capsys):
    common = ["--connect", router]
    summary_path = tmp_path / "summary.json"
    with GraphWatcher.open(router) as watcher:
        on_bus: list[float] = []  # every command's stamp, as this session saw it: what the bridge had to log
        watcher.transport.subscribe(Keys().cmd_vel, lambda _key, payload: on_bus.append(TWIST.decode(payload).stamp))
        start_graph(processes, "paper_obstacle", common, members=("apf", "lyapunov", "navigator"))
        doomed = processes.start("doomed", apfnav_argv("bridge", "--save", str(tmp_path / "doomed.rrd"), *common))
        watcher.wait_until(lambda w: "rerun_bridge" in w.alive, what="the doomed bridge up")
        sim_args = ("--speed", "1", "--summary", str(summary_path))
        sim = start_graph(processes, "paper_obstacle", common, sim_args=sim_args, members=("sim",))["sim"]
        watcher.wait_for_sim_time(2.0)
        doomed.kill()  # mid-run, while it is logging
        watcher.wait_until(lambda w: "rerun_bridge" not in w.alive, what="the doomed bridge's token gone")
        killed_at = watcher.wait_for_sim_time(watcher.latest()[0] + 1.0)  # the graph ran on without it
        late = subprocess.Popen(
            apfnav_argv("bridge", "paper_obstacle", "--save", str(tmp_path / "late.rrd"), *common),
            env=processes.env,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            try:
                watcher.wait_until(lambda w: "rerun_bridge" in w.alive, what="the late bridge up")
                sim.popen.wait(timeout=120)
                watcher.wait_until(
                    lambda w: "rerun_bridge" in w.status and SUMMARY_LOGGED in w.status["rerun_bridge"].detail,
                    what="the late bridge logging the run summary",
                )
            except AssertionError as exc:  # with what the bridge said (a traceback, a warning)
                late.terminate()
                _, stderr = late.communicate(timeout=60)
                raise AssertionError(
                    f"{exc}; the late bridge (exit {late.returncode}) said:\n{stderr[-3000:]}"
                ) from None
            late.terminate()
            _, stderr = late.communicate(timeout=60)
        finally:
            late.kill()
    summary = summary_from_json(summary_path.read_bytes())
    assert summary.outcome == "reached" and summary.collisions == 0
    assert read_recording(tmp_path / "doomed.rrd").rows.get("world/robot", 0) > 0  # it was up and logging
    rec = read_recording(tmp_path / "late.rrd")
    assert len(rec.static_points["world/obstacles"][0]) == 1  # the map, although its put came long before
    t_robot, _ = rec.positions["world/robot"]
    assert t_robot[0] > killed_at  # it joined mid-run ...
    assert t_robot[-1] == pytest.approx(summary.sim_time_s)  # ... and saw everything to the end
    assert any("reached" in text for text in rec.texts)
    t_v, _ = rec.scalars["plots/v"]
    # Every command the bus carried from the bridge's first one on (not one per 20 ms: under load the
    # controller may skip a step, and that is no drop of the bridge's).
    logged = {round(float(t), 6) for t in t_v}
    carried = {round(t, 6) for t in on_bus if t >= t_v[0]}
    assert len(carried - logged) <= 2, f"the bridge dropped commands {sorted(carried - logged)}"
    lag = re.search(r"lag p50 ([\d.]+) us, p99 ([\d.]+) us", stderr)
    assert lag, stderr[-2000:]
    with capsys.disabled():
        print(f"\n[bridge at 50 Hz real time] arrival→logged lag p50 {lag.group(1)} us, p99 {lag.group(2)} us")


def loopback_bridge(rrd: Path):
    """A bridge on an in-memory bus, recording to ``rrd`` (closed by the caller)."""
    import rerun as rr

    from apfnav.common.service import ServiceShell
    from apfnav.common.transport import LoopbackBus
    from apfnav.services.rerun_bridge.core import BridgeCore
    from apfnav.services.rerun_bridge.service import SERVICE, RerunBridge

    rr.init("apfnav-test", spawn=False)
    rr.set_sinks(rr.FileSink(str(rrd)))
    bus = LoopbackBus()
    shell = ServiceShell(SERVICE, bus.endpoint(), Keys())
    return bus, shell, RerunBridge(shell, BridgeCore())


def a_summary(sim_time_s: float = 12.0):
    from apfnav.common.messages import RunSummary

    return RunSummary(
        scenario="paper_obstacle", outcome="reached", time_to_goal_s=sim_time_s, sim_time_s=sim_time_s,
        path_length_m=4.0, min_clearance_m=0.3, final_position_error_m=0.01, final_heading_rad=0.0, final_x=4.0,
        final_y=4.5, collisions=0, stalls=0, steps=round(sim_time_s / 0.02), wall_time_s=sim_time_s,
        steps_per_s=50.0, loop_latency_us=None,
    )  # fmt: skip


def sim_status(state: str) -> bytes:
    from apfnav.common.codec import encode
    from apfnav.common.messages import Status

    return encode(
        Status(service="sim", state=state, received=0, rejected=0, published=0, last_error="", last_stamp=0.0)
    )


def test_the_bridge_status_keeps_saying_the_summary_is_logged_until_the_next_run(tmp_path):
    from apfnav.common.codec import encode

    bus, shell, bridge = loopback_bridge(tmp_path / "run.rrd")
    keys, details = Keys(), []
    for _ in range(248):  # the summary is item 249: the status change after it is item 250, a lag update
        bridge.enqueue(list)
    bus.put(keys.run_summary, encode(a_summary()))
    bus.put(keys.status("sim"), sim_status("finished"))
    for _ in range(300):  # and another lag update
        bridge.enqueue(list)
    bridge.enqueue(list, after=lambda: details.append(shell.board.snapshot().detail))
    bus.put(keys.status("sim"), sim_status("running"))  # a new run: that summary is no longer the news
    bridge.enqueue(list, after=lambda: details.append(shell.board.snapshot().detail))
    bridge.close()
    shell.close()
    assert details[0].startswith(SUMMARY_LOGGED + "; logged ") and SUMMARY_LOGGED not in details[1]
    assert sum("run over: reached" in text for text in read_recording(tmp_path / "run.rrd").texts) == 1


def test_a_bridge_that_missed_the_summary_queries_for_it_when_the_sim_finishes_and_logs_it_once(tmp_path):
    import threading

    from apfnav.common.codec import encode

    bus, shell, bridge = loopback_bridge(tmp_path / "run.rrd")
    keys, summary, asked = Keys(), a_summary(), threading.Event()
    bus.endpoint().serve(keys.run_summary, lambda: asked.set() or encode(summary))  # the sim, as it ends
    bus.put(keys.status("sim"), sim_status("running"))
    assert not asked.is_set()
    bus.put(keys.status("sim"), sim_status("finished"))  # its summary's put never reached the bridge
    assert asked.wait(60.0), "the bridge did not query for the missed summary"
    deadline = time.monotonic() + 60.0  # only a bound on a hang: the answer is logged on the worker thread
    while SUMMARY_LOGGED not in shell.board.snapshot().detail:
        assert time.monotonic() < deadline, "the queried summary was not logged"
        time.sleep(0.01)
    bus.put(keys.run_summary, encode(summary))  # the same summary again (a put that was only late)
    bridge.close()
    shell.close()
    assert sum("run over: reached" in text for text in read_recording(tmp_path / "run.rrd").texts) == 1


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    # The viewer asks for web fonts from outside; only loopback may be reached.
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
]


def red_pixels(pixels):
    """Pixels of the obstacles' red (shaded, so a hue test rather than an exact colour)."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return int(np.count_nonzero((r > 110) & (g < 0.5 * r) & (b < 0.5 * r)))


def screenshot_pixels(png_path):
    import matplotlib.image as mpimg

    return (mpimg.imread(png_path)[..., :3] * 255).astype(int)


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").path.exists(CHROMIUM), reason="Debian's chromium is not installed")
def test_the_web_viewer_shows_a_recorded_run_in_a_real_browser(recorded_run, processes, tmp_path):
    from playwright.sync_api import sync_playwright

    from apfnav.common.processes import free_loopback_port, wait_for_port
    from apfnav.services.rerun_bridge.service import web_viewer_url

    path, _ = recorded_run
    grpc_port, web_port = free_loopback_port(), free_loopback_port()
    processes.start("view", apfnav_argv("view", str(path), "--grpc-port", str(grpc_port), "--web-port", str(web_port)))
    assert wait_for_port("127.0.0.1", web_port, 60) and wait_for_port("127.0.0.1", grpc_port, 60)
    screenshot = tmp_path / "web_viewer.png"
    with sync_playwright() as pw:
        # Playwright gives every launch a fresh, empty profile of its own.
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(web_viewer_url("127.0.0.1", web_port, grpc_port), wait_until="load", timeout=60_000)
            page.wait_for_selector("canvas", timeout=60_000)
            # The wasm viewer needs real seconds to load and lay out: screenshot until the map is drawn.
            deadline = time.monotonic() + 90.0
            while True:
                page.screenshot(path=str(screenshot))
                red = red_pixels(screenshot_pixels(screenshot))
                if red > 300 or time.monotonic() > deadline:
                    break
                page.wait_for_timeout(1_000)
        finally:
            browser.close()
    pixels = screenshot_pixels(screenshot)
    # Content, not a loading screen or a blank page: the obstacle disk is drawn in its red.
    assert red > 300, f"no obstacle drawn ({red} red pixels); see {screenshot}"
    # ... and the page is not one flat colour (the viewer's panels are mostly white; plots and text add the rest).
    _, counts = np.unique(pixels.reshape(-1, 3), axis=0, return_counts=True)
    assert counts.max() < 0.97 * counts.sum() and len(counts) > 200, f"a near-blank page; see {screenshot}"
    keep = __import__("os").environ.get("APFNAV_SCREENSHOT_DIR")  # how docs/web_viewer.png is made
    if keep:
        __import__("shutil").copy(screenshot, Path(keep) / "web_viewer.png")
