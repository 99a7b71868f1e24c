"""Status, liveliness and bad input, over a real router."""

import subprocess

import msgspec
import pytest

from apfnav.common.codec import encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Twist
from apfnav.common.processes import apfnav_argv
from apfnav.tools.launch import start_graph
from tests.integration.conftest import GraphWatcher

pytestmark = pytest.mark.integration
KEYS = Keys()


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
    start_graph(
        processes, "paper_no_obstacle", ["--connect", router], members=("apf", "lyapunov", "navigator"), lockstep=True
    )
    with GraphWatcher.open(router, mode="client") as watcher:
        session = watcher.transport.session
        watcher.wait_until(lambda w: {"apf", "lyapunov"} <= w.alive, what="apf and lyapunov alive")

        # Each service reads three of these keys and counts what it dropped. A liveliness token can
        # reach us before every one of a service's subscriptions has, so the garbage goes out in
        # rounds until each service has counted at least one full round's worth.
        def counted_a_round(w):
            return all(w.status.get(s) and w.status[s].rejected >= 3 * len(GARBAGE) for s in ("apf", "lyapunov"))

        for _ in range(10):
            for key in (KEYS.odom, KEYS.desired_pose, KEYS.goal, KEYS.obstacles):
                for payload in GARBAGE:
                    session.put(key, payload)
            try:
                watcher.wait_until(counted_a_round, timeout_s=2.0)
                break
            except AssertionError:
                continue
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
        watcher.wait_until(lambda w: w.status["apf"].published > 1000 and w.status["lyapunov"].published > 1000)
        processes.get("apf").stop()
        watcher.wait_until(lambda w: "apf" not in w.alive, what="the liveliness token gone with its process")
