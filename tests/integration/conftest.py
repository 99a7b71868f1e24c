"""Fixtures for integration tests: real processes on a Zenoh router on loopback.

Every process a test starts carries a unique marker in its environment, so the
test can find (and, on failure, kill by PID) exactly its own processes, and
assert that none is left behind.
"""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from apfnav.common.processes import ProcessGroup, apfnav_argv, free_loopback_port, wait_for_port

MARKER_ENV = "APFNAV_TEST_MARKER"
REPO = Path(__file__).resolve().parents[2]


def pids_with_marker(marker: str) -> list[int]:
    """PIDs of live processes whose environment carries ``marker``."""
    needle = f"{MARKER_ENV}={marker}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                stat = (entry / "stat").read_text()
                if ") Z" not in stat:  # zombies are already dead
                    found.append(int(entry.name))
        except OSError:
            continue
    return found


@pytest.fixture
def marker():
    """A unique marker; on teardown every process still carrying it is killed and reported."""
    value = uuid.uuid4().hex
    yield value
    deadline = time.monotonic() + 10.0  # grandchildren get SIGTERM from PR_SET_PDEATHSIG: give them a moment
    while (leftovers := pids_with_marker(value)) and time.monotonic() < deadline:
        time.sleep(0.1)
    described = []
    for pid in leftovers:
        try:
            described.append(
                f"{pid}: {(Path('/proc') / str(pid) / 'cmdline').read_bytes().replace(bytes(1), b' ')[:200]}"
            )
        except OSError:
            described.append(str(pid))
    for pid in leftovers:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not leftovers, f"processes left running: {described}"


@pytest.fixture
def env(marker):
    return os.environ | {MARKER_ENV: marker, "APFNAV_LOG": "WARNING"}


@pytest.fixture
def processes(env):
    """A ProcessGroup stopped at teardown, pass or fail."""
    group = ProcessGroup(env=env, cwd=str(REPO))
    yield group
    group.stop_all(timeout_s=3.0)


@pytest.fixture
def router(processes):
    """A router on a free loopback port; yields its endpoint."""
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    processes.start("router", apfnav_argv("router", "--listen", endpoint))
    assert wait_for_port("127.0.0.1", port, 15.0), "router did not start"
    return endpoint


def run_launcher(env, *args: str, timeout_s: float = 240.0) -> tuple[int, dict, str]:
    """``apfnav run ARGS --json``: (exit status, summary, stderr)."""
    done = subprocess.run(
        [sys.executable, "-m", "apfnav", "run", *args, "--json", "--quiet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )
    lines = done.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {}
    return done.returncode, summary, done.stderr
