"""The stack end to end: real processes, a real Zenoh router on loopback."""

import json
import signal
import subprocess
import sys
import time

import pytest

from apfnav.common.messages import summary_to_builtins
from apfnav.common.scenario import bundled_scenario_names, load_scenario
from apfnav.services.graph import run_in_process
from tests.envelope import envelope_violations
from tests.integration.conftest import REPO, pids_with_marker, run_launcher

pytestmark = pytest.mark.integration

NO_REMEDY_NEEDED = ["paper_no_obstacle", "paper_obstacle", "narrow_gap"]
#: Fields that depend on the machine's speed, not on the robot's motion.
TIMING_FIELDS = {"wall_time_s", "steps_per_s", "loop_latency_us", "lockstep_timeouts", "overruns"}


def motion_of(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING_FIELDS}


@pytest.mark.parametrize("clock", [["--lockstep"], ["--speed", "8"]], ids=["lockstep", "realtime-x8"])
@pytest.mark.parametrize("name", bundled_scenario_names())
def test_every_scenario_meets_its_envelope(env, name, clock):
    scenario = load_scenario(name)
    rc, summary, stderr = run_launcher(env, name, *clock)
    assert envelope_violations(summary, scenario) == [], stderr[-2000:]
    assert rc == (0 if scenario.expected.outcome == "reached" else 1)
    assert (
        summary["loop_latency_us"]["p50"] > 0 and summary["loop_latency_us"]["p99"] >= summary["loop_latency_us"]["p50"]
    )


@pytest.mark.parametrize("name", NO_REMEDY_NEEDED)
def test_scenarios_that_need_no_remedy_are_reached_by_the_plain_field(env, name):
    rc, summary, stderr = run_launcher(env, name, "--lockstep", "--no-remedies")
    assert envelope_violations(summary, load_scenario(name)) == [], stderr[-2000:]
    assert rc == 0


def test_lockstep_runs_are_identical_and_equal_the_in_process_loop(env, tmp_path):
    _, first, _ = run_launcher(env, "paper_obstacle", "--lockstep", "--summary", str(tmp_path / "a.json"))
    _, second, _ = run_launcher(env, "paper_obstacle", "--lockstep")
    reference = summary_to_builtins(run_in_process(load_scenario("paper_obstacle")))
    assert first["outcome"] == "reached"
    assert motion_of(first) == motion_of(second)
    assert motion_of(first) == motion_of(reference) | {"clock": "lockstep", "speed": 0.0}
    assert json.loads((tmp_path / "a.json").read_text()) == first


def test_bad_scenario_exits_2_and_names_the_problem(env, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[workspace]\nx_min = 0.0\n')
    done = subprocess.run([sys.executable, "-m", "apfnav", "run", str(bad)], env=env, capture_output=True, text=True)
    assert done.returncode == 2
    assert str(bad) in done.stderr and "workspace" in done.stderr


def test_bad_flag_exits_2(env):
    done = subprocess.run([sys.executable, "-m", "apfnav", "run", "--speed", "fast"], env=env, capture_output=True)
    assert done.returncode == 2


def start_launcher(env, *args):
    return subprocess.Popen(
        [sys.executable, "-m", "apfnav", "run", *args, "--json", "--quiet"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_children(marker, launcher, count, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        children = [p for p in pids_with_marker(marker) if p != launcher.pid]
        if len(children) >= count:
            return children
        time.sleep(0.1)
    raise AssertionError("the launcher did not start its children")


def cmdline(pid):
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().split(b"\0")


def test_ctrl_c_stops_every_process_and_reports_an_error_outcome(env, marker):
    launcher = start_launcher(env, "paper_obstacle", "--speed", "1")
    try:
        wait_for_children(marker, launcher, 4)
        time.sleep(2.0)
        launcher.send_signal(signal.SIGINT)
        out, _ = launcher.communicate(timeout=30)
    finally:
        launcher.kill()
    assert launcher.returncode == 1
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["outcome"] == "error" and "signal" in summary["detail"]
    assert pids_with_marker(marker) == []


def test_a_child_that_dies_ends_the_run_with_an_error_and_no_orphans(env, marker):
    launcher = start_launcher(env, "paper_obstacle", "--speed", "1")
    try:
        children = wait_for_children(marker, launcher, 4)
        apf = next(pid for pid in children if b"apf" in cmdline(pid))
        time.sleep(1.0)
        subprocess.run(["kill", "-9", str(apf)], check=True)
        out, _ = launcher.communicate(timeout=30)
    finally:
        launcher.kill()
    assert launcher.returncode == 1
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["outcome"] == "error" and "apf exited" in summary["detail"]
    assert pids_with_marker(marker) == []


def test_launcher_uses_an_existing_router_with_client_sessions(env, router):
    rc, summary, stderr = run_launcher(env, "paper_no_obstacle", "--lockstep", "--connect", router, "--mode", "client")
    assert (rc, summary["outcome"]) == (0, "reached"), stderr[-2000:]


def test_each_service_by_hand_against_one_router(env, router, processes, tmp_path):
    """What the README tells a user to do in four terminals, with both entry points."""
    common = ["--connect", router]
    processes.start("apf", [sys.executable, "-m", "services.apf", "--scenario", "narrow_gap", *common])
    processes.start("lyapunov", [sys.executable, "-m", "apfnav", "lyapunov", "--scenario", "narrow_gap", *common])
    summary_path = tmp_path / "summary.json"
    for episode in range(2):  # a second sim run against the same long-lived services starts afresh
        sim = subprocess.run(
            [sys.executable, "-m", "services.sim", "narrow_gap", "--lockstep", "--summary", str(summary_path), *common],
            env=env,
            cwd=REPO,
            timeout=120,
            capture_output=True,
            text=True,
        )
        assert sim.returncode == 0, (episode, sim.stderr[-2000:])
        summary = json.loads(summary_path.read_text())
        assert summary["outcome"] == "reached" and summary["steps"] > 500, (episode, summary)
