"""The stack end to end: real processes, a real Zenoh router on loopback."""

import signal
import subprocess
import sys

import pytest

from apfnav.common.messages import summary_from_json
from apfnav.common.scenario import load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from tests.envelope import envelope_violations, motion_of
from tests.integration.conftest import REPO, GraphWatcher, pids_with_marker, run_launcher

pytestmark = pytest.mark.integration

NO_REMEDY_NEEDED = ["paper_no_obstacle", "paper_obstacle", "narrow_gap"]
ORIGINAL_FIVE = ["paper_no_obstacle", "paper_obstacle", "goal_near_obstacle", "narrow_gap", "u_trap"]


#: Lockstep envelopes are the in-process loop's to check (tests/test_reference_loop.py, every scenario in
#: every mode); the processes are checked equal to it on one scenario per obstacle source (below). Real
#: time is about pacing, which neither the source nor the obstacles change: the five original scenarios
#: from the map (a route engaged in u_trap) and crossing_mover layered, the default; one runs by default.
REALTIME = [pytest.param(name, "map", marks=pytest.mark.slow) for name in ORIGINAL_FIVE] + [
    pytest.param("crossing_mover", "scan", marks=pytest.mark.slow),
    ("crossing_mover", "layered"),
]


@pytest.mark.parametrize(("name", "mode"), REALTIME)
def test_a_real_time_run_meets_the_scenario_s_envelope(env, name, mode):
    scenario = load_scenario(name)
    rc, summary, stderr = run_launcher(env, name, "--obstacles", mode, "--speed", "4")
    assert envelope_violations(summary, scenario) == [], stderr[-2000:]
    assert rc == (0 if scenario.expected.outcome_for("smooth") == "reached" else 1)
    assert summary.loop_latency_us.p50 > 0 and summary.loop_latency_us.p99 >= summary.loop_latency_us.p50


@pytest.mark.slow
@pytest.mark.parametrize("name", NO_REMEDY_NEEDED)
def test_scenarios_that_need_no_remedy_are_reached_by_the_plain_field(env, name):
    rc, summary, stderr = run_launcher(env, name, "--lockstep", "--no-goal-factor", "--no-vortex", "--profile", "paper")
    assert envelope_violations(summary, load_scenario(name), "paper") == [], stderr[-2000:]
    assert rc == 0


@pytest.mark.parametrize(
    ("name", "mode"),
    [  # the default set keeps one; the composed and shell tests hold the others' loops in-process too
        ("paper_obstacle", "map"),
        pytest.param("crossing_mover", "scan", marks=pytest.mark.slow),
        pytest.param("room_door", "layered", marks=pytest.mark.slow),
    ],
)
def test_lockstep_runs_are_identical_and_equal_the_in_process_loop(env, tmp_path, name, mode):
    """One scenario per obstacle source (from the scan with the lidar's noise on, too): the processes over
    Zenoh give the in-process loop's summary, so its envelopes (every scenario, every mode) are theirs."""
    _, first, errors = run_launcher(env, name, "--lockstep", "--obstacles", mode, "--summary", str(tmp_path / "a.json"))
    _, second, _ = run_launcher(env, name, "--lockstep", "--obstacles", mode)
    reference = run_in_process(load_scenario(name), GraphSettings(obstacles=mode))
    assert first.outcome == "reached", (first.detail, errors[-3000:])
    assert motion_of(first) == motion_of(second)
    assert motion_of(first) == motion_of(reference)
    assert summary_from_json((tmp_path / "a.json").read_bytes()) == first


@pytest.mark.slow
def test_a_localized_lockstep_run_equals_the_in_process_loop_and_meets_the_drift_envelope(env):
    """``apfnav run --localize``: apfnav localize puts map_pose, which the planner, controller and navigator
    take; over Zenoh the run is the in-process loop's, and it meets drift_corridor's envelope."""
    name = "next/drift_corridor"
    _, summary, errors = run_launcher(env, name, "--lockstep", "--obstacles", "map", "--localize")
    reference = run_in_process(load_scenario(name), GraphSettings(obstacles="map", localize=True))
    assert summary.outcome == "reached", (summary.detail, errors[-3000:])
    assert motion_of(summary) == motion_of(reference)
    assert envelope_violations(summary, load_scenario(name)) == []
    assert summary.localization_error_m is not None and summary.localization_error_m.p95 <= 0.03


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


def cmdline(pid):
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().split(b"\0")


def interrupt_a_run(env, marker, router, interrupt, status=1):
    """Start ``apfnav run`` on ``router``, ``interrupt(watcher, launcher)`` once the robot is under way;
    the summary it printed. Afterwards no process of the run is left (the fixture's router is not its),
    and the launcher ended with ``status``."""
    with GraphWatcher.open(router) as watcher:
        launcher = start_launcher(env, "paper_obstacle", "--speed", "1", "--connect", router)
        try:
            watcher.wait_until(lambda w: {"sim", "apf", "lyapunov"} <= w.alive, what="the graph alive")
            watcher.wait_for_sim_time(1.0)
            interrupt(launcher)
            out, _ = launcher.communicate(timeout=30)
        finally:
            launcher.kill()
    assert launcher.returncode == status
    assert [p for p in pids_with_marker(marker) if cmdline(p)[3:4] != [b"router"]] == []
    return summary_from_json(out.strip().splitlines()[-1])


def test_ctrl_c_stops_every_process_and_reports_an_error_outcome(env, marker, router):
    ctrl_c = lambda launcher: launcher.send_signal(signal.SIGINT)  # noqa: E731
    summary = interrupt_a_run(env, marker, router, ctrl_c, status=128 + signal.SIGINT)  # 130, as a shell expects
    assert summary.outcome == "error" and "signal" in summary.detail
    assert summary.sim_time_s >= 1.0  # the sim's own summary, cut short: where the robot really was


def test_a_child_that_dies_ends_the_run_with_an_error_and_no_orphans(env, marker, router):
    def kill_apf(launcher):
        children = [pid for pid in pids_with_marker(marker) if pid != launcher.pid]
        apf = next(pid for pid in children if cmdline(pid)[3:4] == [b"apf"])
        subprocess.run(["kill", "-9", str(apf)], check=True)

    summary = interrupt_a_run(env, marker, router, kill_apf)
    assert summary.outcome == "error" and "apf exited" in summary.detail


@pytest.mark.slow
def test_launcher_takes_the_router_from_the_environment_and_connect_more_than_once(env, router):
    rc, summary, stderr = run_launcher(env | {"APFNAV_ROUTER": router}, "paper_no_obstacle", "--lockstep")
    assert (rc, summary.outcome) == (0, "reached"), stderr[-2000:]
    # A dead endpoint first and the real one second: the services try both.
    dead = "tcp/127.0.0.1:9"
    rc, summary, stderr = run_launcher(env, "paper_no_obstacle", "--lockstep", "--connect", dead, "--connect", router)
    assert (rc, summary.outcome) == (0, "reached"), stderr[-2000:]


@pytest.mark.slow
def test_launcher_with_only_a_dead_router_named_starts_none_of_its_own(env):
    rc, summary, _ = run_launcher(
        env | {"APFNAV_ROUTER": "tcp/127.0.0.1:9"}, "paper_no_obstacle", "--lockstep", "--timeout-s", "5"
    )
    assert rc == 1 and summary.outcome == "error" and "wall seconds" in summary.detail


@pytest.mark.slow
def test_launcher_uses_an_existing_router_with_client_sessions(env, router):
    rc, summary, stderr = run_launcher(env, "paper_no_obstacle", "--lockstep", "--connect", router, "--mode", "client")
    assert (rc, summary.outcome) == (0, "reached"), stderr[-2000:]


def test_each_service_by_hand_against_one_router(env, router, processes, tmp_path):
    """What the README tells a user to do in five terminals, with both entry points."""
    common = ["--connect", router]
    processes.start("apf", [sys.executable, "-m", "services.apf", "narrow_gap", *common])
    processes.start("lyapunov", [sys.executable, "-m", "apfnav", "lyapunov", "narrow_gap", *common])
    processes.start("navigator", [sys.executable, "-m", "apfnav", "navigator", "narrow_gap", "--lockstep", *common])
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
        summary = summary_from_json(summary_path.read_bytes())
        assert summary.outcome == "reached" and summary.steps > 500, (episode, summary)


def test_json_output_pipes_into_a_reader_and_a_closed_pipe_is_no_traceback(env):
    """``apfnav run --json | jq``: stdout is the summary alone (the router it starts speaks on stderr);
    a reader that closes early gets 141, as a program killed by SIGPIPE, and no traceback."""
    run = [sys.executable, "-m", "apfnav", "run", "paper_no_obstacle", "--lockstep", "--json"]
    # The acceptance's pipe, as a shell runs it: | python -c 'import json,sys; json.load(sys.stdin)'.
    reader = f"{sys.executable} -c 'import json,sys; print(json.load(sys.stdin)[\"outcome\"])'"
    whole = subprocess.run(
        ["bash", "-c", f'set -o pipefail; "$@" | {reader}', "bash", *run],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    assert whole.returncode == 0, whole.stderr[-2000:]
    assert whole.stdout == "reached\n"  # the whole of stdout was one JSON object
    assert "apfnav router listening on" in whole.stderr
    piped = subprocess.run(
        ["bash", "-c", 'set -o pipefail; "$@" | true', "bash", *run],  # true: closed before the summary
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    assert piped.returncode == 141 and "Traceback" not in piped.stderr and "BrokenPipe" not in piped.stderr


@pytest.mark.parametrize("graph", [[], ["--composed"]])
def test_run_s_time_limit_ends_the_episode_at_that_sim_time(env, graph):
    rc, summary, stderr = run_launcher(env, "paper_obstacle", "--lockstep", *graph, "--time-limit-s", "1.5")
    assert summary is not None, stderr[-2000:]
    assert rc == 1 and summary.outcome == "timeout" and summary.sim_time_s == pytest.approx(1.5, abs=0.03), summary
