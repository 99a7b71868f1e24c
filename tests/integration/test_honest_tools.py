"""Tools with nobody to talk to say so in one line and exit non-zero; signals end them with 128 + N.

Each case runs the real command against a real endpoint with nothing behind it (a free loopback
port), or a real router with nobody subscribed.
"""

import json
import re
import signal
import subprocess
import time

import pytest

from apfnav.common.processes import apfnav_argv, free_loopback_port
from tests.test_bag import step_messages, write_bag


def apfnav(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(apfnav_argv(*args), capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture
def dead() -> str:
    """An endpoint nothing listens on."""
    return f"tcp/127.0.0.1:{free_loopback_port()}"


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert ".rs:" not in lines[0] and "Traceback" not in stderr, stderr  # no Rust or Python internals
    return lines[0]


def test_health_without_a_router_names_the_router_it_tried(dead):
    done = apfnav("health", "apf", "--connect", dead, "--timeout-s", "1")
    assert done.returncode == 1
    assert one_line(done.stderr) == (
        f"apfnav health: no router at {dead} (start one with apfnav router, or name it with --connect ENDPOINT)"
    )


def test_goal_without_a_router_or_without_a_navigator_says_so(dead, router):
    alone = apfnav("goal", "1", "2", "--connect", dead, "--timeout-s", "1")
    assert alone.returncode == 1 and one_line(alone.stderr).startswith(f"apfnav goal: no router at {dead} ")
    unheard = apfnav("goal", "1", "2", "--connect", router, "--timeout-s", "1")
    assert unheard.returncode == 1 and unheard.stdout == ""
    assert one_line(unheard.stderr) == (
        "apfnav goal: no navigator answered on robot/navigate/goal (is apfnav navigator running?)"
    )


@pytest.mark.slow
def test_goal_with_a_navigator_is_accepted_or_rejected_with_why(router, processes):
    processes.start("navigator", apfnav_argv("navigator", "paper_obstacle", "--no-mission", "--connect", router))
    done = apfnav("goal", "1", "2", "--connect", router, "--timeout-s", "20")
    assert done.returncode == 0, done.stderr
    assert re.fullmatch(r"goal [0-9a-f]{32} accepted\n", done.stdout)
    inside = apfnav("goal", "2.5", "2.75", "--connect", router, "--timeout-s", "20")
    assert inside.returncode == 1 and inside.stdout == ""
    assert one_line(inside.stderr).startswith("apfnav goal: goal rejected: (2.5, 2.75) is inside an obstacle")


@pytest.mark.slow
def test_replay_without_a_router_names_the_one_it_started_and_that_nobody_listened(tmp_path):
    write_bag(tmp_path / "b.mcap", step_messages(20))  # 64 samples: the map, 2 scans, 20 steps, a status
    done = apfnav("replay", str(tmp_path / "b.mcap"), "--speed", "0")
    assert done.returncode == 1, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("apfnav replay: nobody listened: 64 samples replayed onto a router of its own (tcp/")
    assert last.endswith("): name the stack's router with --connect ENDPOINT"), last


def stopped_after(argv: list[str], seconds: float) -> subprocess.CompletedProcess:
    """Run ``argv``, Ctrl-C it after ``seconds``: what it said and its status."""
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(seconds)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return subprocess.CompletedProcess(argv, process.returncode, out, err)


@pytest.mark.slow
def test_record_that_got_nothing_says_why_and_exits_1(dead, tmp_path):
    done = stopped_after(apfnav_argv("record", str(tmp_path / "r.mcap"), "--connect", dead), 2.0)
    assert done.returncode == 1, done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        f"apfnav record: nothing recorded to {tmp_path / 'r.mcap'}: no router at {dead} "
        "(start one with apfnav router, or name it with --connect ENDPOINT)"
    )


@pytest.mark.slow
def test_record_on_a_silent_router_says_nothing_was_published(router, tmp_path):
    done = stopped_after(apfnav_argv("record", str(tmp_path / "r.mcap"), "--connect", router), 3.0)
    assert done.returncode == 1, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last == f"apfnav record: nothing recorded to {tmp_path / 'r.mcap'}: nothing was published on robot/**"


@pytest.mark.slow
def test_bridge_that_logged_nothing_says_why_and_exits_1(dead, tmp_path):
    pytest.importorskip("rerun", reason="the viewer extra (pip install 'apfnav[viewer]')")
    done = stopped_after(apfnav_argv("bridge", "--save", str(tmp_path / "x.rrd"), "--connect", dead), 3.0)
    assert done.returncode == 1, done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(f"apfnav bridge: nothing logged: no router at {dead} ")


@pytest.mark.slow
def test_a_service_stopped_by_ctrl_c_exits_130_and_by_sigterm_143(router):
    for signum in (signal.SIGINT, signal.SIGTERM):
        process = subprocess.Popen(
            apfnav_argv("router", "--listen", f"tcp/127.0.0.1:{free_loopback_port()}"),
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert "listening on" in process.stderr.readline()
            process.send_signal(signum)
            assert process.wait(timeout=30) == 128 + signum
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def test_bench_json_is_the_only_thing_on_stdout_and_parses():
    """``apfnav bench --json | python -c 'import json,sys; json.load(sys.stdin)'``, on its quickest section."""
    done = apfnav("bench", "--quick", "--only", "codec", "--json")
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)  # the whole of stdout is one JSON document
    assert sorted(results["sections"]) == ["codec"] and results["mode"] == "quick"
    assert "apfnav bench: codec ..." in done.stderr  # progress goes to stderr
