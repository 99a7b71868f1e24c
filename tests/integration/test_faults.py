"""Fault injection with real processes: kills, restarts, a router restart, a garbage flood."""

import os
import random
import signal
import threading
import time

import msgspec
import pytest
import zenoh

from apfnav.common.codec import encode
from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, Status, Twist, summary_from_json
from apfnav.common.scenario import load_scenario
from apfnav.tools.launch import start_graph
from tests.envelope import envelope_violations
from tests.integration.conftest import GraphWatcher

pytestmark = pytest.mark.integration
KEYS = Keys()
SCENARIO = "paper_obstacle"
SPEED = "3"


def start_graph_without_sim(processes, endpoint, *, mode="peer"):
    connection = ["--connect", endpoint, "--mode", mode]
    start_graph(processes, SCENARIO, connection, members=("apf", "lyapunov", "navigator"))
    return connection


def start_sim(processes, connection, summary_path):
    sim_args = ("--speed", SPEED, "--summary", str(summary_path))
    return start_graph(processes, SCENARIO, connection, sim_args=sim_args, members=("sim",))["sim"]


def finish(sim, summary_path, timeout_s=120.0):
    sim.popen.wait(timeout=timeout_s)
    return summary_from_json(summary_path.read_bytes())


def finish_reached(sim, summary_path):
    """The sim's summary, which must say the goal was reached without a collision."""
    summary = finish(sim, summary_path)
    assert summary.outcome == "reached" and summary.collisions == 0, summary
    return summary


def report(capsys, line):
    with capsys.disabled():
        print(f"\n{line}")


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["apf", "lyapunov"])
def test_killed_service_stops_the_robot_within_half_a_second_and_the_run_recovers_after_restart(
    victim, router, processes, tmp_path, capsys
):
    connection = start_graph_without_sim(processes, router)
    with GraphWatcher.open(router) as watcher:
        sim = start_sim(processes, connection, tmp_path / "summary.json")
        watcher.wait_until(lambda w: w.samples and w.samples[-1][0] > 5.0 and w.samples[-1][1] > 0.1)
        victim_argv = processes.get(victim).popen.args
        killed_at, _ = watcher.latest()  # read first: the delay measured is an upper bound
        processes.get(victim).kill()  # SIGKILL: no goodbye
        stopped_at = watcher.wait_until(
            lambda w: next((t for t, v in w.samples if t > killed_at and v == 0.0), None), timeout_s=20.0
        )
        assert stopped_at - killed_at <= 0.5, f"robot still moving {stopped_at - killed_at:.2f} s after the kill"
        watcher.wait_for_sim_time(stopped_at + 1.0)  # a second of sim time without the victim
        assert all(v == 0.0 for t, v in watcher.after(stopped_at)), "the robot moved without a full graph"
        restarted_at, _ = watcher.latest()
        processes.start(victim, victim_argv)
        moving_at = watcher.wait_until(
            lambda w: next((t for t, v in w.samples if t > restarted_at and v > 0.0), None), timeout_s=30.0
        )
        summary = finish_reached(sim, tmp_path / "summary.json")
    report(
        capsys,
        f"[{victim} kill -9] stopped {stopped_at - killed_at:.2f} s (sim) after the kill; moving again "
        f"{moving_at - restarted_at:.2f} s (sim) after the restart was started; reached at {summary.time_to_goal_s} s",
    )


@pytest.mark.slow
def test_router_restart_is_survived_with_client_sessions(router_process, processes, tmp_path, capsys):
    endpoint = router_process.endpoint
    connection = start_graph_without_sim(processes, endpoint, mode="client")
    with GraphWatcher.open(endpoint, mode="client") as watcher:
        sim = start_sim(processes, connection, tmp_path / "summary.json")
        watcher.wait_for_sim_time(4.0)
        processes.get("router").kill()
        killed_at, _ = watcher.latest()
        time.sleep(1.5)  # the fault itself: the router stays down this long
        router_process.start(processes)
        back_at = watcher.wait_until(lambda w: next((t for t, v in w.samples if t > killed_at + 0.1), None), 30)
        moving_at = watcher.wait_until(lambda w: next((t for t, v in w.samples if t > back_at and v > 0.0), None), 30)
        summary = finish_reached(sim, tmp_path / "summary.json")
    report(
        capsys,
        f"[router kill -9, 1.5 s down] odometry seen again at {back_at:.2f} s (sim), moving at "
        f"{moving_at:.2f} s; reached at {summary.time_to_goal_s} s (undisturbed: ~22 s)",
    )


def garbage_payloads(rng: random.Random) -> list[bytes]:
    """One round of every kind of bad input.

    Not included: well-formed odometry with a plausible stamp. Until the real
    stream has passed that stamp it is indistinguishable from the sim's own
    (the planner's backward-stamp check is unit-tested); keeping impostors off
    ``robot/odom`` is the job of access control, not of the decoders.
    """
    nan, inf = float("nan"), float("inf")
    stamp = rng.uniform(0.0, 100.0)
    return [
        rng.randbytes(rng.randint(0, 200)),  # random bytes
        msgspec.msgpack.encode([1, "two", {"three": 3}]),  # valid msgpack, wrong shape
        msgspec.msgpack.encode({"x": 1.0, "y": 2.0}),  # right-ish shape, no tag
        encode(Status(service="evil", state="running")),  # valid message of the wrong type
        msgspec.msgpack.encode({"type": "Odometry", "stamp": stamp, "x": nan, "y": 0.0, "theta": 0.0}),
        msgspec.msgpack.encode({"type": "Twist", "stamp": stamp, "v": inf, "omega": 0.0}),
        msgspec.msgpack.encode({"type": "Twist", "stamp": -1.0, "v": 0.2, "omega": 0.0}),  # negative stamp
        msgspec.msgpack.encode({"type": "Goal", "x": 1e300, "y": 0.0}),  # huge
        msgspec.msgpack.encode({"type": "DesiredPose", "stamp": stamp, "x": 0.0, "y": 0.0, "theta": -inf}),
        encode(Twist(stamp=stamp, v=0.26, omega=1.8)),  # valid, answering no odometry the sim published
        encode(Twist(stamp=0.0, v=0.26, omega=1.8)),  # valid, backward stamp
        encode(DesiredPose(stamp=stamp, x=9.0, y=9.0, theta=0.0)),  # forged desired pose
    ]


class GarbageFlood(threading.Thread):
    """Publishes every bad input on every key, as fast as it can up to ``rate_hz`` per key."""

    KEYS_FLOODED = (KEYS.odom, KEYS.desired_pose, KEYS.cmd_vel, KEYS.goal, KEYS.obstacles, KEYS.run_summary)

    def __init__(self, session: zenoh.Session, rate_hz: float = 1000.0):
        super().__init__(daemon=True)
        self.session = session
        self.rate_hz = rate_hz
        self.stop = threading.Event()
        self.sent = 0

    def run(self):
        rng = random.Random(7)
        publishers = [self.session.declare_publisher(k) for k in self.KEYS_FLOODED]
        oversized = b"\x92" + b"\x00" * (4 * 1024 * 1024)
        period = 1.0 / self.rate_hz
        next_at = time.perf_counter()
        rounds = 0
        while not self.stop.is_set():
            for payload in garbage_payloads(rng):
                for publisher in publishers:
                    publisher.put(payload)
                    self.sent += 1
                next_at += period
                delay = next_at - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            rounds += 1
            if rounds % 20 == 0:  # megabytes are sent now and then, not thousands of times a second
                for publisher in publishers:
                    publisher.put(oversized)
                    self.sent += 1


@pytest.mark.slow
def test_a_garbage_flood_during_a_whole_run_changes_nothing(router, processes, tmp_path, capsys):
    connection = start_graph_without_sim(processes, router)
    with GraphWatcher.open(router) as watcher:
        flood = GarbageFlood(watcher.transport.session)
        flood.start()
        started = time.monotonic()
        sim = start_sim(processes, connection, tmp_path / "summary.json")
        try:
            summary = finish(sim, tmp_path / "summary.json")
        finally:
            flood.stop.set()
            flood.join(5)
        elapsed = time.monotonic() - started
        # The counts as each service reports them after the run (status goes out every second).
        status = watcher.wait_until(
            lambda w: all(s in w.status and w.status[s].rejected > 100 for s in ("sim", "apf", "lyapunov"))
            and dict(w.status),
            timeout_s=10.0,
            what="every service reporting the flood it rejected",
        )
    for name in ("apf", "lyapunov"):
        assert processes.get(name).exited() is None, f"{name} died"
    assert envelope_violations(summary, load_scenario(SCENARIO)) == []
    report(
        capsys,
        f"[garbage flood] {flood.sent} bad payloads in {elapsed:.1f} s ({flood.sent / elapsed:.0f}/s); "
        f"rejected: sim {status['sim'].rejected}, apf {status['apf'].rejected}, "
        f"lyapunov {status['lyapunov'].rejected}; outcome {summary.outcome} at {summary.time_to_goal_s} s",
    )


def test_sigterm_stops_a_service_promptly(router, processes):
    with GraphWatcher.open(router) as watcher:
        start_graph_without_sim(processes, router)
        watcher.wait_until(lambda w: "apf" in w.alive, what="apf alive")
        service = processes.get("apf")
        os.kill(service.pid, signal.SIGTERM)
        assert service.popen.wait(timeout=5) == 128 + signal.SIGTERM  # stopped by it, cleanly
        watcher.wait_until(lambda w: "apf" not in w.alive, what="apf's token withdrawn")
