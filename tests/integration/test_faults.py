"""Fault injection with real processes: kills, restarts, a router restart, a garbage flood."""

import json
import os
import random
import signal
import threading
import time

import msgspec
import pytest
import zenoh

from apfnav.common.codec import Codec, InvalidMessageError, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, Odometry, Status, Twist
from apfnav.common.processes import apfnav_argv, free_loopback_port, wait_for_port
from apfnav.common.scenario import load_scenario
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from tests.envelope import envelope_violations

pytestmark = pytest.mark.integration
KEYS = Keys()
ODOM = Codec(Odometry)
STATUS = Codec(Status)
SCENARIO = "paper_obstacle"
SPEED = "3"


class OdomRecorder:
    """Every odometry the sim publishes, as (stamp, v), plus the services' latest status."""

    def __init__(self, session: zenoh.Session):
        self.samples: list[tuple[float, float]] = []
        self.status: dict[str, Status] = {}
        self._lock = threading.Lock()
        session.declare_subscriber(KEYS.odom, self._on_odom)
        session.declare_subscriber(KEYS.all_status, self._on_status)

    def _on_odom(self, sample):
        try:
            odom = ODOM.decode(sample.payload.to_bytes())
        except InvalidMessageError:
            return  # the garbage flood also lands here
        with self._lock:
            self.samples.append((odom.stamp, odom.v))

    def _on_status(self, sample):
        try:
            status = STATUS.decode(sample.payload.to_bytes())
        except InvalidMessageError:
            return
        with self._lock:
            self.status[status.service] = status

    def latest(self) -> tuple[float, float]:
        with self._lock:
            return self.samples[-1] if self.samples else (0.0, 0.0)

    def wait_until(self, predicate, timeout_s=60.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                samples = list(self.samples)
            found = predicate(samples)
            if found is not None:
                return found
            time.sleep(0.02)
        raise AssertionError("condition not reached in time")

    def after(self, stamp):
        with self._lock:
            return [s for s in self.samples if s[0] > stamp]


def start_graph(processes, endpoint, *, mode="peer"):
    common = ["--connect", endpoint, "--mode", mode]
    argv = {
        "apf": apfnav_argv("apf", "--scenario", SCENARIO, *common),
        "lyapunov": apfnav_argv("lyapunov", "--scenario", SCENARIO, *common),
    }
    for name, args in argv.items():
        processes.start(name, args)
    return argv, common


def start_sim(processes, common, summary_path):
    return processes.start(
        "sim", apfnav_argv("sim", SCENARIO, "--speed", SPEED, "--summary", str(summary_path), *common)
    )


def finish(sim, summary_path, timeout_s=120.0):
    sim.popen.wait(timeout=timeout_s)
    return json.loads(summary_path.read_text())


@pytest.mark.parametrize("victim", ["apf", "lyapunov"])
def test_killed_service_stops_the_robot_within_half_a_second_and_the_run_recovers_after_restart(
    victim, router, processes, tmp_path, capsys
):
    argv, common = start_graph(processes, router)
    with open_session(ConnectionOptions(mode="peer", connect=(router,))) as session:
        recorder = OdomRecorder(session)
        sim = start_sim(processes, common, tmp_path / "summary.json")
        recorder.wait_until(lambda s: True if s and s[-1][0] > 5.0 and s[-1][1] > 0.1 else None)
        processes.get(victim).kill()  # SIGKILL: no goodbye
        killed_at, _ = recorder.latest()
        stopped_at = recorder.wait_until(
            lambda s: next((t for t, v in s if t > killed_at and v == 0.0), None), timeout_s=20.0
        )
        assert stopped_at - killed_at <= 0.5, f"robot still moving {stopped_at - killed_at:.2f} s after the kill"
        time.sleep(1.0)
        assert all(v == 0.0 for t, v in recorder.after(stopped_at)), "the robot moved without a full graph"
        restarted_at, _ = recorder.latest()
        processes.start(victim, argv[victim])
        moving_at = recorder.wait_until(
            lambda s: next((t for t, v in s if t > restarted_at and v > 0.0), None), timeout_s=30.0
        )
        summary = finish(sim, tmp_path / "summary.json")
    assert summary["outcome"] == "reached" and summary["collisions"] == 0, summary
    with capsys.disabled():
        print(
            f"\n[{victim} kill -9] stopped {stopped_at - killed_at:.2f} s (sim) after the kill; moving again "
            f"{moving_at - restarted_at:.2f} s (sim) after the restart was started; reached at "
            f"{summary['time_to_goal_s']} s"
        )


def test_router_restart_is_survived_with_client_sessions(processes, env, tmp_path, capsys):
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router_argv = apfnav_argv("router", "--listen", endpoint)
    processes.start("router", router_argv)
    assert wait_for_port("127.0.0.1", port, 15.0)
    _, common = start_graph(processes, endpoint, mode="client")
    with open_session(ConnectionOptions(mode="client", connect=(endpoint,))) as session:
        recorder = OdomRecorder(session)
        sim = start_sim(processes, common, tmp_path / "summary.json")
        recorder.wait_until(lambda s: True if s and s[-1][0] > 4.0 else None)
        processes.get("router").kill()
        killed_at, _ = recorder.latest()
        time.sleep(1.5)
        processes.start("router", router_argv)
        assert wait_for_port("127.0.0.1", port, 15.0)
        back_at = recorder.wait_until(lambda s: next((t for t, v in s if t > killed_at + 0.1), None), timeout_s=30)
        moving_at = recorder.wait_until(lambda s: next((t for t, v in s if t > back_at and v > 0.0), None), 30)
        summary = finish(sim, tmp_path / "summary.json")
    assert summary["outcome"] == "reached" and summary["collisions"] == 0, summary
    with capsys.disabled():
        print(
            f"\n[router kill -9, 1.5 s down] odometry seen again at {back_at:.2f} s (sim), moving at "
            f"{moving_at:.2f} s; reached at {summary['time_to_goal_s']} s (undisturbed: ~22 s)"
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


def test_a_garbage_flood_during_a_whole_run_changes_nothing(router, processes, tmp_path, capsys):
    _, common = start_graph(processes, router)
    with open_session(ConnectionOptions(mode="peer", connect=(router,))) as session:
        recorder = OdomRecorder(session)
        flood = GarbageFlood(session)
        flood.start()
        started = time.monotonic()
        sim = start_sim(processes, common, tmp_path / "summary.json")
        try:
            summary = finish(sim, tmp_path / "summary.json")
        finally:
            flood.stop.set()
            flood.join(5)
        elapsed = time.monotonic() - started
        time.sleep(1.2)  # one more status round after the run
        status = dict(recorder.status)
    for name in ("apf", "lyapunov"):
        assert processes.get(name).exited() is None, f"{name} died"
    assert envelope_violations(summary, load_scenario(SCENARIO)) == []
    assert status["sim"].rejected > 100 and status["apf"].rejected > 100 and status["lyapunov"].rejected > 100
    with capsys.disabled():
        print(
            f"\n[garbage flood] {flood.sent} bad payloads in {elapsed:.1f} s ({flood.sent / elapsed:.0f}/s); "
            f"rejected: sim {status['sim'].rejected}, apf {status['apf'].rejected}, "
            f"lyapunov {status['lyapunov'].rejected}; outcome {summary['outcome']} at {summary['time_to_goal_s']} s"
        )


def test_sigterm_stops_a_service_promptly(router, processes):
    service = processes.start("apf", apfnav_argv("apf", "--scenario", SCENARIO, "--connect", router))
    time.sleep(1.0)
    os.kill(service.pid, signal.SIGTERM)
    assert service.popen.wait(timeout=5) == 0
