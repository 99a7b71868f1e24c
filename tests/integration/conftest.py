"""Fixtures for integration tests: real processes on a Zenoh router on loopback.

Every process a test starts carries a unique marker in its environment, so the
test can find (and, on failure, kill by PID) exactly its own processes, and
assert that none is left behind.
"""

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from apfnav.common.codec import Codec, InvalidMessageError
from apfnav.common.keys import Keys
from apfnav.common.messages import Odometry, RunSummary, Status, summary_from_json
from apfnav.common.processes import ProcessGroup
from apfnav.common.transport import ZenohTransport
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from apfnav.tools.launch import Router, start_router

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
def router_process(processes) -> Router:
    """A router on a free loopback port (restartable: it knows its argv)."""
    return start_router(processes)


@pytest.fixture
def router(router_process) -> str:
    """The endpoint of a router on a free loopback port."""
    return router_process.endpoint


def run_launcher(env, *args: str, timeout_s: float = 240.0) -> tuple[int, RunSummary | None, str]:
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
    # With --json stdout is the summary and nothing else (apfnav run --json | jq), whatever the children print.
    assert len(lines) <= 1, f"stdout is more than the summary: {done.stdout[:2000]!r}"
    return done.returncode, summary_from_json(lines[-1]) if lines else None, done.stderr


class GraphWatcher:
    """A test's own session on the graph: every odometry as (stamp, v), each service's latest status, who is alive.

    Tests wait on these conditions (:meth:`wait_until`) instead of sleeping.
    """

    ODOM = Codec(Odometry)
    STATUS = Codec(Status)

    def __init__(self, transport: ZenohTransport, keys: Keys | None = None):
        self.transport = transport
        keys = keys or Keys()
        self.samples: list[tuple[float, float]] = []
        self.status: dict[str, Status] = {}
        self.alive: set[str] = set()
        self._lock = threading.Lock()
        prefix = keys.alive("")
        transport.subscribe(keys.odom, self._on_odom)
        transport.subscribe(keys.all_status, self._on_status)
        transport.watch_tokens(keys.all_alive, lambda key, up: self._on_token(key.removeprefix(prefix), up))

    @classmethod
    def open(cls, endpoint: str, mode: str = "peer", **options) -> "GraphWatcher":
        transport = ZenohTransport(open_session(ConnectionOptions(mode=mode, connect=(endpoint,), **options)))
        return cls(transport, Keys(options.get("namespace", Keys().namespace)))

    def close(self):
        self.transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

    def _on_odom(self, _key, payload):
        try:
            odom = self.ODOM.decode(payload)
        except InvalidMessageError:
            return  # a garbage flood lands here too
        with self._lock:
            self.samples.append((odom.stamp, odom.v))

    def _on_status(self, _key, payload):
        try:
            status = self.STATUS.decode(payload)
        except InvalidMessageError:
            return
        with self._lock:
            self.status[status.service] = status

    def _on_token(self, service, alive):
        with self._lock:
            (self.alive.add if alive else self.alive.discard)(service)

    def latest(self) -> tuple[float, float]:
        with self._lock:
            return self.samples[-1] if self.samples else (0.0, 0.0)

    def after(self, stamp: float) -> list[tuple[float, float]]:
        with self._lock:
            return [s for s in self.samples if s[0] > stamp]

    def wait_until(self, predicate, timeout_s: float = 60.0, what: str = "condition"):
        """The first truthy value of ``predicate(self)`` (evaluated under the lock), or AssertionError."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = predicate(self)
            if found:
                return found
            time.sleep(0.02)
        raise AssertionError(f"{what} not reached within {timeout_s} s")

    def wait_for_sim_time(self, stamp: float, timeout_s: float = 60.0) -> float:
        """Wait until odometry past ``stamp`` (sim seconds) was seen; its stamp."""
        return self.wait_until(
            lambda w: w.samples and w.samples[-1][0] > stamp and w.samples[-1][0], timeout_s, f"sim time {stamp} s"
        )
