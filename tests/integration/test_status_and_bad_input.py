"""Status, liveliness and bad input, over a real router."""

import subprocess
import threading
import time

import msgspec
import pytest
import zenoh

from apfnav.common.codec import Codec, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Status, Twist
from apfnav.common.processes import apfnav_argv
from apfnav.common.zenoh_session import ConnectionOptions, open_session

pytestmark = pytest.mark.integration
KEYS = Keys()
STATUS = Codec(Status)


class Watcher:
    """Collects status messages and liveliness changes."""

    def __init__(self, session: zenoh.Session):
        self.status: dict[str, Status] = {}
        self.alive: set[str] = set()
        self._lock = threading.Lock()
        session.declare_subscriber(KEYS.all_status, self._on_status)
        session.liveliness().declare_subscriber(KEYS.all_alive, self._on_token, history=True)

    def _on_status(self, sample):
        status = STATUS.decode(sample.payload.to_bytes())
        with self._lock:
            self.status[status.service] = status

    def _on_token(self, sample):
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)

    def wait(self, predicate, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if predicate(self):
                    return True
            time.sleep(0.05)
        return False


GARBAGE = [
    b"",
    b"\xc1\xff\x00 not msgpack",
    msgspec.msgpack.encode([1, 2, 3]),
    encode(Twist(stamp=0.0, v=0.1, omega=0.0)),  # right encoding, wrong type for odom/desired_pose
    msgspec.msgpack.encode({"type": "Odometry", "stamp": 0.0, "x": float("nan"), "y": 0.0, "theta": 0.0}),
    msgspec.msgpack.encode({"type": "Goal", "x": float("inf"), "y": 0.0}),
    b"\x00" * (2 * 1024 * 1024),
]


def test_services_report_status_and_liveliness_and_survive_garbage(env, router, processes, tmp_path):
    processes.start("apf", apfnav_argv("apf", "--scenario", "paper_no_obstacle", "--connect", router))
    processes.start("lyapunov", apfnav_argv("lyapunov", "--scenario", "paper_no_obstacle", "--connect", router))
    with open_session(ConnectionOptions(mode="client", connect=(router,))) as session:
        watcher = Watcher(session)
        assert watcher.wait(lambda w: {"apf", "lyapunov"} <= w.alive), watcher.alive

        # Each service reads three of these keys and counts what it dropped. A liveliness token can
        # reach us before every one of a service's subscriptions has, so the garbage goes out in
        # rounds until each service has counted at least one full round's worth.
        def counted_a_round(w):
            return all(w.status.get(s) and w.status[s].rejected >= 3 * len(GARBAGE) for s in ("apf", "lyapunov"))

        for _ in range(10):
            for key in (KEYS.odom, KEYS.desired_pose, KEYS.goal, KEYS.obstacles):
                for payload in GARBAGE:
                    session.put(key, payload)
            if watcher.wait(counted_a_round, timeout_s=2.0):
                break
        assert counted_a_round(watcher), watcher.status
        assert watcher.status["apf"].last_error
        sim = subprocess.run(
            apfnav_argv("sim", "paper_no_obstacle", "--lockstep", "--connect", router),
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert sim.returncode == 0, sim.stderr[-2000:]
        assert {"apf", "lyapunov"} <= watcher.alive
        assert watcher.wait(lambda w: w.status["apf"].published > 1000 and w.status["lyapunov"].published > 1000)
        processes.get("apf").stop()
        assert watcher.wait(lambda w: "apf" not in w.alive), "liveliness token outlived its process"
