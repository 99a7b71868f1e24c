"""``apfnav run``: one scenario end to end, each service its own OS process.

Starts a router on a free loopback port (unless ``--connect`` names one), then
the sim, the APF and the controller; shows progress (sim time, distance to the
goal, speed) on stderr; when the sim ends the episode it reads the run summary
the sim wrote, stops every child by PID and writes/prints the summary.
A child that dies early, a wall-clock timeout or Ctrl-C ends the run with
outcome ``error``. Exit status: 0 reached, 1 any other outcome, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

from apfnav.common.argtypes import positive_float
from apfnav.common.codec import Codec, InvalidMessageError
from apfnav.common.keys import Keys
from apfnav.common.messages import Odometry
from apfnav.common.processes import ProcessGroup, apfnav_argv, free_loopback_port, wait_for_port
from apfnav.common.scenario import DEFAULT_SCENARIO, Scenario, ScenarioError, load_scenario
from apfnav.common.service import LOG_LEVEL_ENV
from apfnav.common.zenoh_session import ConfigError, ConnectionOptions, open_session

EXIT_REACHED, EXIT_OTHER, EXIT_BAD_INPUT = 0, 1, 2
ODOM = Codec(Odometry)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"scenario file or shipped name (default {DEFAULT_SCENARIO})",
    )
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="deterministic lockstep clock")
    clock.add_argument("--speed", type=positive_float, default=1.0, help="real-time factor (default 1.0)")
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    parser.add_argument("--json", action="store_true", help="print the summary as the last stdout line")
    parser.add_argument("--connect", metavar="ENDPOINT", help="use this running router instead of starting one")
    parser.add_argument("--mode", choices=("peer", "client"), default="peer", help="services' session mode")
    parser.add_argument("--ns", default="robot", help="key namespace (default robot)")
    parser.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="secure profile: mutual TLS with the certificates in DIR (apfnav certs DIR)",
    )
    parser.add_argument("--no-remedies", action="store_true", help="plain Khatib field: no Ge-Cui factor, no vortex")
    parser.add_argument(
        "--wall-timeout-s",
        type=positive_float,
        help="give up after this many wall seconds (default: from the time limit and speed)",
    )
    parser.add_argument("--record", type=Path, metavar="FILE.rrd", help="record the run to a Rerun file")
    parser.add_argument("--view", action="store_true", help="watch it in Rerun's native viewer (needs a display)")
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve Rerun's web viewer on 127.0.0.1 (prints its URL; Ctrl-C ends it after the run)",
    )
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    parser.add_argument("--verbose", "-v", action="store_true", help="services log at INFO")


class Progress:
    """Latest odometry, for the progress line; fed by a Zenoh subscriber."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.latest: Odometry | None = None

    def on_sample(self, sample) -> None:  # noqa: ANN001 - zenoh.Sample
        try:
            self.latest = ODOM.decode(sample.payload.to_bytes())
        except InvalidMessageError:
            pass  # the services count bad input; the progress line only needs good odometry

    def line(self) -> str | None:
        odom = self.latest
        if odom is None:
            return None
        goal = self.scenario.goal
        distance = math.hypot(odom.x - goal.x, odom.y - goal.y)
        return (
            f"t={odom.stamp:7.2f}s  distance to goal {distance:6.3f} m  "
            f"v={odom.v:+.3f} m/s  omega={odom.omega:+.2f} rad/s"
        )


def _wait_alive(session: object, key: str, timeout_s: float, stop: threading.Event) -> bool:
    """True once a liveliness token on ``key`` exists."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        if any(reply.ok is not None for reply in session.liveliness().get(key, timeout=1.0)):  # type: ignore[attr-defined]
            return True
        stop.wait(0.1)
    return False


def _error_summary(scenario: Scenario, detail: str, wall_s: float) -> dict:
    return {
        "scenario": scenario.name,
        "outcome": "error",
        "time_to_goal_s": None,
        "sim_time_s": 0.0,
        "path_length_m": 0.0,
        "min_clearance_m": None,
        "final_position_error_m": None,
        "final_heading_rad": None,
        "collisions": 0,
        "stalls": 0,
        "wall_time_s": round(wall_s, 3),
        "steps_per_s": 0.0,
        "loop_latency_us": None,
        "detail": detail,
    }


def _metres(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f} m"


def _print_summary(summary: dict) -> None:
    lat = summary.get("loop_latency_us") or {}
    lines = [
        f"scenario         {summary['scenario']}",
        f"outcome          {summary['outcome']}" + (f"  ({summary['detail']})" if summary.get("detail") else ""),
        f"time to goal     {summary['time_to_goal_s']} s (sim)",
        f"sim time         {summary['sim_time_s']} s",
        f"path length      {summary['path_length_m']:.3f} m",
        f"min clearance    {_metres(summary['min_clearance_m'])}",
        f"final error      {_metres(summary['final_position_error_m'])}",
        f"collisions       {summary['collisions']}   stalls {summary['stalls']}",
        f"steps/s          {summary['steps_per_s']}   wall {summary['wall_time_s']} s",
        f"loop latency     p50 {lat.get('p50')} us  p99 {lat.get('p99')} us",
    ]
    print("\n".join(lines), flush=True)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        Keys(args.ns)
    except (ScenarioError, ValueError) as exc:
        print(f"apfnav run: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    scenario_arg = str(args.scenario)
    started = time.perf_counter()
    stop = threading.Event()
    stop_reason = ""

    def _on_signal(signum: int, _frame: object) -> None:
        nonlocal stop_reason
        stop_reason = f"stopped by signal {signum}"
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    env = dict(os.environ)
    env.setdefault(LOG_LEVEL_ENV, "INFO" if args.verbose else "WARNING")
    wall_timeout = args.wall_timeout_s or (scenario.time_limit_s / (args.speed if not args.lockstep else 20.0) + 60.0)
    summary: dict | None = None
    with tempfile.TemporaryDirectory(prefix="apfnav-run-") as tmp, ProcessGroup(env=env) as group:
        summary_path = Path(tmp) / "summary.json"
        if args.connect:
            endpoint = args.connect
        else:
            port = free_loopback_port()
            endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
            secure_router = ["--secure", str(args.secure)] if args.secure else []
            group.start("router", apfnav_argv("router", "--listen", endpoint, *secure_router))
            if not wait_for_port("127.0.0.1", port, 15.0):
                print(f"apfnav run: the router did not start listening on {endpoint}", file=sys.stderr)
                return EXIT_OTHER
        mode = "client" if args.secure else args.mode  # the secure profile routes everything through the router
        common = ["--connect", endpoint, "--mode", mode, "--ns", args.ns]
        if args.secure:
            common += ["--secure", str(args.secure)]
        clock = ["--lockstep"] if args.lockstep else ["--speed", str(args.speed)]
        remedies = ["--no-goal-factor", "--no-vortex"] if args.no_remedies else []
        keys = Keys(args.ns)
        progress = Progress(scenario)
        try:
            session = open_session(
                ConnectionOptions(mode=mode, connect=(endpoint,), secure_dir=args.secure, namespace=args.ns)
            )
            session.declare_subscriber(keys.odom, progress.on_sample)
        except ConfigError as exc:
            print(f"apfnav run: progress display off: {exc}", file=sys.stderr)
            session = None
        watching = bool(args.record or args.view or args.serve)
        if watching:
            sinks = [
                *(["--save", str(args.record)] if args.record else []),
                *(["--spawn"] if args.view else []),
                *(["--serve"] if args.serve else []),
            ]
            group.start("bridge", apfnav_argv("bridge", "--scenario", scenario_arg, *sinks, *common))
            if session is None or not _wait_alive(session, keys.alive("rerun_bridge"), 60.0, stop):
                print("apfnav run: the Rerun bridge did not come up", file=sys.stderr)
                return EXIT_OTHER
        group.start("apf", apfnav_argv("apf", "--scenario", scenario_arg, *remedies, *common))
        group.start("lyapunov", apfnav_argv("lyapunov", "--scenario", scenario_arg, *common))
        wait_for = ["--wait-for", "rerun_bridge"] if watching else []  # record from the very first step
        sim = group.start(
            "sim", apfnav_argv("sim", scenario_arg, *clock, *wait_for, "--summary", str(summary_path), *common)
        )
        next_line = time.monotonic() + 1.0
        while not stop.is_set():
            if sim.exited() is not None:
                break
            dead = group.first_exited(exclude=("sim",))
            if dead is not None:
                stop_reason = f"{dead.name} exited early with status {dead.exited()}"
                break
            if time.perf_counter() - started > wall_timeout:
                stop_reason = f"no result within {wall_timeout:.0f} wall seconds"
                break
            if not args.quiet and time.monotonic() >= next_line:
                line = progress.line()
                if line:
                    print(line, file=sys.stderr, flush=True)
                next_line += 1.0
            stop.wait(0.05)
        if summary_path.exists():
            summary = json.loads(summary_path.read_text())
        if watching:
            stop.wait(1.0)  # the last odometry and the summary reach the bridge
            if args.serve and not stop.is_set():
                print("apfnav run: run over; the web viewer keeps serving until Ctrl-C", file=sys.stderr, flush=True)
                while not stop.is_set() and group.get("bridge").exited() is None:
                    stop.wait(0.2)
            group.get("bridge").stop(timeout_s=60.0)  # it flushes the recording on SIGTERM
        if session is not None:
            session.close()
        group.stop_all()
    if summary is None or summary.get("outcome") == "error" and stop_reason:
        summary = _error_summary(
            scenario, stop_reason or "the sim ended without a summary", time.perf_counter() - started
        )
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        _print_summary(summary)
    return EXIT_REACHED if summary["outcome"] == "reached" else EXIT_OTHER
