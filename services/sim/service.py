"""The sim's Zenoh shell: owns sim time, publishes odometry and the map, applies cmd_vel.

Clock modes (docs/contract/time.md):

- real time: one step per ``period / speed`` on absolute monotonic deadlines;
  the newest valid cmd_vel is applied at each step (the firmware's behaviour).
- lockstep: publish odom k, wait for the cmd_vel answering k (re-sending odom k
  after ``--lockstep-timeout-s`` of wall time), apply it, step. Deterministic.

Before the clock starts the sim primes the graph: it re-sends odom 0 until a
cmd_vel answers it, so sim time is not spent while the other processes start.
The episode ends on reached/stalled (from the controller's command state), a
collision, or the scenario's time limit; the summary is put on
``<ns>/run/summary`` and written to ``--summary``. Exit status 0 if reached.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec

from apfnav.common.argtypes import float_in, positive_float
from apfnav.common.clock import RealTimePacer
from apfnav.common.codec import TWIST, InvalidMessageError
from apfnav.common.keys import Keys
from apfnav.common.messages import RunSummary, Twist, summary_to_json, write_summary
from apfnav.common.scenario import DEFAULT_SCENARIO, Fleet, Scenario, ScenarioError, load_world
from apfnav.common.service import ServiceShell, add_scenario_argument
from apfnav.common.settings import add_struct_arguments, struct_from_args
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.fleet import fleet_namespace
from apfnav.services.sim.core import SimConfig, build_sim, step_episode

SERVICE = "sim"
#: Command states that mean the graph is not whole yet (no planner, no goal).
NOT_AN_ANSWER = frozenset({"holding", "waiting"})


class CommandInbox:
    """cmd_vel as it arrives on the Zenoh thread, handed to the stepping thread.

    Only a command answering an odometry the sim has published, and not older
    than the last one taken, is accepted: a stale, future or backward stamp is
    rejected (and never moves the robot).
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: Twist | None = None
        self._published_at: dict[float, float] = {}  # recent odom stamp -> wall time first put
        self._measured: set[float] = set()
        self.latencies_s: list[float] = []
        self._taken_stamp = -1.0
        self.latest_arrival_s = 0.0  # perf_counter() when the newest command arrived

    def odom_published(self, stamp: float, wall_s: float) -> None:
        with self._cond:
            self._published_at.setdefault(stamp, wall_s)
            if len(self._published_at) > 64:
                for old in sorted(self._published_at)[:-32]:
                    del self._published_at[old]
                    self._measured.discard(old)

    def offer(self, command: Twist) -> None:
        now = time.perf_counter()
        with self._cond:
            published = self._published_at.get(command.stamp)
            if published is None:
                raise InvalidMessageError(f"cmd_vel stamp {command.stamp} answers no recent odometry")
            if command.stamp < self._taken_stamp:
                raise InvalidMessageError(f"cmd_vel stamp {command.stamp} is older than the command in force")
            if command.stamp not in self._measured:
                self._measured.add(command.stamp)
                self.latencies_s.append(now - published)
            if self._latest is None or command.stamp >= self._latest.stamp:
                self._latest = command
                self.latest_arrival_s = now
            self._cond.notify_all()

    def take_latest(self) -> Twist | None:
        """The newest accepted command answering a newer odometry than the last taken (real time)."""
        with self._cond:
            command = self._latest
            if command is None or command.stamp <= self._taken_stamp:
                return None
            self._taken_stamp = command.stamp
            return command

    def wait_for(self, stamp: float, timeout_s: float) -> Twist | None:
        """The command answering ``stamp`` from a complete graph (lockstep), or None after ``timeout_s``.

        A ``holding`` or ``waiting`` answer (the controller has no planner or no goal)
        does not count: in lockstep, sim time stands still until the graph is whole.
        """
        deadline = time.perf_counter() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.stamp != stamp or self._latest.state in NOT_AN_ANSWER:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            command = self._latest
            self._taken_stamp = command.stamp
            return command


@dataclass(frozen=True)
class EpisodeSettings:
    """How the sim service runs its episode: the clock, and whom it waits for."""

    lockstep: bool = False
    speed: float = 1.0
    lockstep_timeout_s: float = 0.5
    settle_s: float = 0.5
    wait_for: frozenset[str] = frozenset()
    controller: str = "lyapunov"
    time_limit_s: float | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> EpisodeSettings:
        return cls(
            lockstep=args.lockstep,
            speed=args.speed,
            lockstep_timeout_s=args.lockstep_timeout_s,
            settle_s=args.settle_s,
            wait_for=frozenset(args.wait_for),
            controller=args.controller,
            time_limit_s=args.time_limit_s,
        )


class SimService:
    """Runs one episode of a scenario over a service shell."""

    def __init__(self, shell: ServiceShell, scenario: Scenario, config: SimConfig, episode: EpisodeSettings) -> None:
        self.shell = shell
        if episode.time_limit_s is not None:
            scenario = msgspec.structs.replace(scenario, time_limit_s=episode.time_limit_s)
        self.sim, self.recorder = build_sim(scenario, config)
        self.lockstep = episode.lockstep
        self.speed = episode.speed
        self.lockstep_timeout_s = episode.lockstep_timeout_s
        self.settle_s = episode.settle_s
        self.inbox = CommandInbox()
        self.lockstep_timeouts = 0
        keys = shell.keys
        self._odom = shell.publisher(keys.odom)
        self._scan = shell.publisher(keys.scan)
        shell.serve(keys.obstacles, scenario.obstacle_map())
        self._summary_pub = shell.publisher(keys.run_summary, express=False)
        shell.subscribe(keys.cmd_vel, TWIST, self.inbox.offer)
        self.controller = episode.controller
        self._controller_alive = threading.Event()
        self.wait_for = set(episode.wait_for)
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()
        shell.watch_alive(self._on_alive)

    def _on_alive(self, service: str, alive: bool) -> None:
        with self._alive_lock:
            (self._alive.add if alive else self._alive.discard)(service)
        if service != self.controller:
            return
        if alive:
            self._controller_alive.set()
        else:
            self._controller_alive.clear()
            self.shell.log.warning("controller %s is gone: stopping the robot", service)

    def _publish_odom(self) -> None:
        """The scan of this step first, when the lidar fires on it (a re-send re-sends the same scan)."""
        scan = self.sim.scan()
        if scan is not None:
            self._scan.put(scan)
        odom = self.sim.odometry()
        self.inbox.odom_published(odom.stamp, time.perf_counter())
        self._odom.put(odom)
        self.shell.note_stamp(odom.stamp)

    def _step(self, command: Twist | None) -> None:
        if not self._controller_alive.is_set():
            # Whatever was last commanded came from a controller that no longer exists.
            self.sim.drop_command()
            command = None
        step_episode(self.sim, self.recorder, command)

    def prime(self) -> Twist | None:
        """Re-send odom 0 until the graph answers it; the answer, or None if stopped first.

        First a short settle: a new session's declarations and the direct peer links
        gossip sets up take a moment. A pure subscriber that must see the very first
        step (the Rerun bridge when recording) is named with ``--wait-for``.
        """
        self.shell.set_state("waiting", "waiting for a cmd_vel answering odom 0")
        if self.shell.stop_event.wait(self.settle_s):
            return None
        # A service's token is declared after its subscriptions and travels the same way, so once
        # this session sees the token it also knows the subscriptions: nothing sent from now is missed.
        while not self.shell.stop_event.is_set():
            with self._alive_lock:
                missing = self.wait_for - self._alive
            if not missing:
                break
            self.shell.set_state("waiting", "waiting for " + ", ".join(sorted(missing)))
            self.shell.stop_event.wait(0.05)
        while not self.shell.stop_event.is_set():
            self._publish_odom()
            command = self.inbox.wait_for(self.sim.stamp, 0.2)
            if command is not None:
                return command
        return None

    def run(self) -> RunSummary:
        shell = self.shell
        # The answer to odom 0 arrives while priming; lockstep applies it exactly like any other.
        command = self.prime()
        if command is None:
            self.recorder.finish("error", "stopped before the graph answered")
            return self._summary(0.0, None)
        shell.set_state("running", "lockstep" if self.lockstep else f"real time x{self.speed:g}")
        started = time.perf_counter()
        self.inbox.latencies_s.clear()  # priming round trips include start-up
        pacer = None if self.lockstep else RealTimePacer(self.sim.config.period_s, self.speed)
        while not shell.stop_event.is_set():
            self._step(command)
            if self.recorder.outcome is not None:
                break
            self._publish_odom()
            if pacer is None and command is not None:  # lockstep: the answer's arrival → the next odometry
                self.shell.board.handler_times.record(time.perf_counter() - self.inbox.latest_arrival_s)
            if pacer is not None:
                pacer.wait_next()
                command = self.inbox.take_latest()
            else:
                command = self.inbox.wait_for(self.sim.stamp, self.lockstep_timeout_s)
                while command is None and not shell.stop_event.is_set():
                    self.lockstep_timeouts += 1
                    shell.log.warning(
                        "no cmd_vel for odom %.2f within %.2fs: re-sending", self.sim.stamp, self.lockstep_timeout_s
                    )
                    self._publish_odom()
                    command = self.inbox.wait_for(self.sim.stamp, self.lockstep_timeout_s)
        if self.recorder.outcome is None:
            self.recorder.finish("error", "stopped by signal")
        wall = time.perf_counter() - started
        return self._summary(wall, pacer)

    def _summary(self, wall_s: float, pacer: RealTimePacer | None) -> RunSummary:
        self.recorder.latencies_s = list(self.inbox.latencies_s)
        return self.recorder.summary(
            self.sim,
            wall_time_s=wall_s,
            steps_per_s=self.sim.step_index / wall_s if wall_s > 0 else 0.0,
            clock="lockstep" if self.lockstep else "realtime",
            speed=0.0 if self.lockstep else self.speed,
            lockstep_timeouts=self.lockstep_timeouts,
            overruns=pacer.overruns if pacer is not None else 0,
            pacing_lateness_s=pacer.lateness_s if pacer is not None else None,
        )

    def run_episode(self) -> RunSummary:
        """:meth:`run`, then stop the robot in the published state and put the summary on the bus."""
        summary = self.run()
        st = self.sim.state
        st.v = st.omega = 0.0
        self._publish_odom()
        self._summary_pub.put(summary)
        self.shell.set_state("finished", f"outcome {summary.outcome}")
        self.shell.log.info("episode over: %s", summary_to_json(summary))
        return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO)
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="deterministic lockstep clock")
    clock.add_argument("--speed", type=positive_float, default=1.0, help="real-time factor (default 1.0)")
    add_struct_arguments(parser, SimConfig)
    parser.add_argument(
        "--lockstep-timeout-s",
        type=positive_float,
        default=0.5,
        help="wall seconds to wait for a cmd_vel before re-sending odom (default 0.5)",
    )
    parser.add_argument(
        "--settle-s",
        type=float_in(0.0, 60.0),
        default=0.5,
        metavar="S",
        help="wall seconds to let the network settle before the first odometry (default 0.5)",
    )
    parser.add_argument(
        "--wait-for",
        action="append",
        default=[],
        metavar="SERVICE",
        help="before the first odometry, wait until this service is alive (repeatable; e.g. rerun_bridge)",
    )
    parser.add_argument(
        "--controller",
        default="lyapunov",
        help="service whose liveliness the robot's motion depends on (default lyapunov)",
    )
    parser.add_argument(
        "--time-limit-s",
        type=positive_float,
        metavar="S",
        help="end the episode after this much sim time (default: the scenario's)",
    )
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_world(args.scenario)
        if isinstance(scenario, Fleet):  # the fleet's keys: <ns>/<robot>/..., ns "fleet" unless given
            args.ns = fleet_namespace(args.ns)
        options = options_from_args(args, identity=SERVICE)
        keys = Keys(args.ns)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav sim: {exc}", file=sys.stderr)
        return 2
    with ServiceShell.connect(SERVICE, options, keys) as shell:
        shell.install_signal_handlers()
        config, episode = struct_from_args(SimConfig, args), EpisodeSettings.from_args(args)
        if isinstance(scenario, Fleet):
            from apfnav.services.sim.fleet_service import FleetSimService  # imports this module

            service: SimService | FleetSimService = FleetSimService(shell, scenario, config, episode)
        else:
            service = SimService(shell, scenario, config, episode)
        shell.start_status()
        summary = service.run_episode()
        if args.summary is not None:
            write_summary(args.summary, summary)
        time.sleep(0.2)  # let the summary and final odometry leave before the session closes
    return 0 if summary.outcome == "reached" else 1
