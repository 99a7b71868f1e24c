"""Bare-Zenoh reference processes for the benchmark: a ping-pong and a three-hop loop.

They use the same session arrangement and messages as the real services but
do no work, so they are the floor the real graph is compared against:

- ``pong``: echoes every sample of ``<ns>/ping`` on ``<ns>/pong``.
- ``ping``: sends N pings back to back, prints one-way latency (RTT/2) samples.
- ``relay``: decodes each message on one key and publishes a trivial answer on another
  (``--fanout``: the controller relay also subscribes to odometry, as apfnav's controller does).
- ``relay-navigator`` (``--navigator``): the navigator's place in a lockstep loop: takes odometry and,
  on each Twist, puts a Goal decided at its stamp on ``<ns>/goal``, which the other relays take too.
- ``source``: the sim's place in the loop: publishes odometry (50 Hz paced, or
  lockstep), waits for the Twist answering it after two relays (``--navigator``: for the Goal the navigator
  relay decided after it, as apfnav's lockstep sim waits for its navigator), prints latency samples.

Each prints one JSON line on stdout and exits; they are started by ``apfnav bench``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh

from apfnav.common.clock import RealTimePacer
from apfnav.common.codec import Codec, encode
from apfnav.common.messages import DesiredPose, Goal, Odometry, Twist
from apfnav.common.zenoh_session import add_connection_args, open_session, options_from_args

ODOM = Codec(Odometry)
DESIRED = Codec(DesiredPose)
TWIST = Codec(Twist)
GOAL = Codec(Goal)


class Answers:
    """Wakes the sender when the answer with the expected sequence number arrives."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest = -1.0
        self.arrivals: dict[float, float] = {}

    def arrived(self, key: float) -> None:
        now = time.perf_counter()
        with self._cond:
            self.arrivals.setdefault(key, now)
            self._latest = max(self._latest, key)
            self._cond.notify_all()

    def wait(self, key: float, timeout_s: float) -> bool:
        deadline = time.perf_counter() + timeout_s
        with self._cond:
            while self._latest < key:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
        return True


def run_pong(session: zenoh.Session, ns: str) -> None:
    pub = session.declare_publisher(f"{ns}/pong", express=True)
    session.declare_subscriber(f"{ns}/ping", lambda s: pub.put(s.payload.to_bytes()))
    threading.Event().wait()


def run_ping(session: zenoh.Session, ns: str, count: int) -> dict:
    answers = Answers()
    pub = session.declare_publisher(f"{ns}/ping", express=True)
    session.declare_subscriber(f"{ns}/pong", lambda s: answers.arrived(ODOM.decode(s.payload.to_bytes()).stamp))
    # Warm up until the pong answers (links may still be forming).
    seq = 0.0
    while True:
        pub.put(encode(Odometry(stamp=seq, x=1.0, y=1.0, theta=0.0)))
        if answers.wait(seq, 0.2):
            break
        seq += 1.0
    one_way_s = []
    for _ in range(count):
        seq += 1.0
        sent = time.perf_counter()
        pub.put(encode(Odometry(stamp=seq, x=1.0, y=1.0, theta=0.0, v=0.2)))
        if answers.wait(seq, 1.0):
            one_way_s.append((answers.arrivals[seq] - sent) / 2.0)
    return {"one_way_s": one_way_s}


def run_relay(session: zenoh.Session, ns: str, stage: str, fanout: bool = False) -> None:
    """``fanout``: each relay also takes what its apfnav service takes besides its input (the controller the
    odometry, both the navigator's goals); the navigator relay always does."""
    if stage == "planner":
        pub = session.declare_publisher(f"{ns}/desired_pose", express=True)

        def on_odom(sample: zenoh.Sample) -> None:
            odom = ODOM.decode(sample.payload.to_bytes())
            pub.put(encode(DesiredPose(stamp=odom.stamp, x=odom.x, y=odom.y, theta=odom.theta)))

        session.declare_subscriber(f"{ns}/odom", on_odom)
    elif stage == "controller":
        pub = session.declare_publisher(f"{ns}/cmd_vel", express=True)

        def on_desired(sample: zenoh.Sample) -> None:
            desired = DESIRED.decode(sample.payload.to_bytes())
            pub.put(encode(Twist(stamp=desired.stamp, v=0.1, omega=0.0)))

        session.declare_subscriber(f"{ns}/desired_pose", on_desired)
        if fanout:  # apfnav's controller also reads odometry: the same fan-out, the same decode
            session.declare_subscriber(f"{ns}/odom", lambda sample: ODOM.decode(sample.payload.to_bytes()))
    else:
        pub = session.declare_publisher(f"{ns}/goal", express=True)

        def on_command(sample: zenoh.Sample) -> None:
            twist = TWIST.decode(sample.payload.to_bytes())
            pub.put(encode(Goal(x=1.0, y=1.0, decided_s=twist.stamp, lockstep=True)))

        session.declare_subscriber(f"{ns}/cmd_vel", on_command)
        session.declare_subscriber(f"{ns}/odom", lambda sample: ODOM.decode(sample.payload.to_bytes()))
    if fanout and stage != "navigator":
        session.declare_subscriber(f"{ns}/goal", lambda sample: GOAL.decode(sample.payload.to_bytes()))
    threading.Event().wait()


def run_source(
    session: zenoh.Session, ns: str, steps: int, rate_hz: float, lockstep: bool, navigator: bool = False
) -> dict:
    answers = Answers()
    pub = session.declare_publisher(f"{ns}/odom", express=True)
    if navigator:  # the step is answered when the navigator's goal for it came; the command is taken too
        session.declare_subscriber(f"{ns}/cmd_vel", lambda s: TWIST.decode(s.payload.to_bytes()))
        session.declare_subscriber(f"{ns}/goal", lambda s: answers.arrived(GOAL.decode(s.payload.to_bytes()).decided_s))
    else:
        session.declare_subscriber(f"{ns}/cmd_vel", lambda s: answers.arrived(TWIST.decode(s.payload.to_bytes()).stamp))
    period = 1.0 / rate_hz
    stamp = 0.0
    while True:  # prime: the loop is whole once odom 0 is answered
        pub.put(encode(Odometry(stamp=stamp, x=0.0, y=0.0, theta=0.0)))
        if answers.wait(stamp, 0.2):
            break
    sent_at: dict[float, float] = {}
    pacer = None if lockstep else RealTimePacer(period)
    started = time.perf_counter()
    for k in range(1, steps + 1):
        stamp = k * period
        sent_at[stamp] = time.perf_counter()
        pub.put(encode(Odometry(stamp=stamp, x=0.0, y=0.0, theta=0.0)))
        if pacer is not None:
            pacer.wait_next()
        else:
            answers.wait(stamp, 1.0)
    elapsed = time.perf_counter() - started
    time.sleep(0.05)
    latencies = [answers.arrivals[s] - t for s, t in sent_at.items() if s in answers.arrivals]
    return {"latency_s": latencies, "steps_per_s": steps / elapsed, "answered": len(latencies), "steps": steps}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m apfnav.tools.bench.nodes")
    parser.add_argument(
        "role", choices=("ping", "pong", "relay-planner", "relay-controller", "relay-navigator", "source")
    )
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--rate-hz", type=float, default=50.0)
    parser.add_argument("--lockstep", action="store_true")
    parser.add_argument("--fanout", action="store_true", help="relays also take what their services take")
    parser.add_argument("--navigator", action="store_true", help="source: a step is answered by the navigator's goal")
    add_connection_args(parser)
    parser.set_defaults(ns="bench")  # its own keys, whatever $APFNAV_NS says
    args = parser.parse_args(argv)
    with open_session(options_from_args(args)) as session:
        if args.role == "pong":
            run_pong(session, args.ns)
        elif args.role.startswith("relay-"):
            run_relay(session, args.ns, args.role.removeprefix("relay-"), args.fanout)
        elif args.role == "ping":
            print(json.dumps(run_ping(session, args.ns, args.count)), flush=True)
        else:
            result = run_source(session, args.ns, args.count, args.rate_hz, args.lockstep, args.navigator)
            print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
