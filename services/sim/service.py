"""The sim's Zenoh shell: owns sim time, publishes odometry and the map, applies cmd_vel.

Clock modes (docs/contract/time.md):

- real time: one step per ``period / speed`` on absolute monotonic deadlines;
  the newest valid cmd_vel is applied at each step (the firmware's behaviour).
- lockstep: publish odom k, wait for the cmd_vel answering k and the navigator's target decided at
  k (re-sending odom k after ``--lockstep-timeout-s`` of wall time), apply them, step. Deterministic.

One service for a world of one and for a fleet: a one-robot scenario's robot has the
namespace's own keys (``robot/odom``), a fleet's robots ``<ns>/<name>/…`` (default ns
``fleet``), each exactly the one-robot contract, so a one-robot tool pointed at
``--ns fleet/r1`` works unchanged. Per robot the sim publishes ``odom`` and ``scan``, serves
``obstacles`` and takes ``cmd_vel`` (a fleet's with one wildcard subscription); a robot moves
only while its own controller's token (``<robot ns>/alive/<controller>``) is up. Real time
steps every robot at once with its newest command; lockstep publishes every robot's odometry
k, waits until every robot still running has answered k (re-sending the odometry of those
that have not), then steps the world.

Before the clock starts the sim primes the graph: it re-sends odom 0 until every robot's
cmd_vel answers it (every 0.2 s, and at once when another service's token appears), so sim time is
not spent while the other processes start, and the first step follows the last of them. The episode
ends when every robot's run is over (its navigator's target says its goal ended: reached, stalled,
unreachable, canceled once at rest; a collision), on a fleet deadlock, or at the time limit; the summary is put on
``<ns>/run/summary`` (a fleet's robots' own on ``<ns>/<name>/run/summary``) and written to
``--summary``. Exit status 0 if reached.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import msgspec

from apfnav.common.argtypes import add_clock_arguments, add_time_limit_argument, float_in, positive_float
from apfnav.common.clock import RealTimePacer
from apfnav.common.codec import GOAL, ODOMETRY, TWIST, InvalidMessageError, encode
from apfnav.common.episode import remember
from apfnav.common.fleet import FleetKeys
from apfnav.common.keys import Keys
from apfnav.common.messages import Goal, Odometry, RunSummary, Twist, summary_to_json, write_summary
from apfnav.common.scenario import DEFAULT_SCENARIO, Fleet, Scenario, ScenarioError, load_world, with_time_limit
from apfnav.common.service import CountingPublisher, ServiceShell, add_scenario_argument
from apfnav.common.settings import add_struct_arguments, struct_from_args
from apfnav.common.stats import LatencySketch
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.fleet import world_namespace
from apfnav.services.sim.core import SimConfig
from apfnav.services.sim.world import WorldSim

SERVICE = "sim"
#: While priming: wall seconds between re-sends of odometry 0, and the slice its answers are awaited in.
PRIME_RESEND_S = 0.2
PRIME_POLL_S = 0.02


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
        self.latencies = LatencySketch()  # fixed memory, however long the run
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
                self.latencies.add(now - published)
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
            while self._latest is None or self._latest.stamp != stamp or not self._latest.answers:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            command = self._latest
            self._taken_stamp = command.stamp
            return command


#: The navigator's recent targets kept by the step they answer.
TARGETS_KEPT = 64


class TargetInbox:
    """The navigator's targets (``goal``) as they arrive, for the stepping thread: in lockstep the one
    decided at a given step (:meth:`wait_for`), in real time the newest not yet taken."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._by_step: OrderedDict[float, Goal] = OrderedDict()
        self._latest: Goal | None = None
        self._taken: Goal | None = None

    def offer(self, target: Goal) -> None:
        with self._cond:
            self._latest = target
            remember(self._by_step, target.decided_s, target, TARGETS_KEPT)
            self._cond.notify_all()

    def take_latest(self) -> Goal | None:
        with self._cond:
            latest = self._latest
            if latest is None or latest.plain() == self._taken:
                return None
            self._taken = latest.plain()
            return latest

    def wait_for(self, stamp: float, timeout_s: float) -> Goal | None:
        deadline = time.perf_counter() + timeout_s
        with self._cond:
            while stamp not in self._by_step:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._by_step[stamp]


@dataclass(frozen=True)
class EpisodeSettings:
    """How the sim service runs its episode: the clock, and whom it waits for."""

    lockstep: bool = False
    speed: float = 1.0
    lockstep_timeout_s: float = 0.5
    settle_s: float = 0.0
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
    """Runs one episode of a world, one robot or many, over a service shell (whose keys are the world's
    namespace: a world of one's robot has them as its own, a fleet's robots ``<ns>/<name>/…``)."""

    def __init__(
        self, shell: ServiceShell, world: Scenario | Fleet, config: SimConfig, episode: EpisodeSettings
    ) -> None:
        self.shell = shell
        world = with_time_limit(world, episode.time_limit_s)
        self.sim = WorldSim(world, config)
        self.episode = episode
        self.keys = FleetKeys(shell.keys.namespace, solo=self.sim.solo)
        self.names = self.sim.names
        self.inboxes = {name: CommandInbox() for name in self.names}
        self.targets = {name: TargetInbox() for name in self.names}
        self.lockstep_timeouts = 0
        self._odom: dict[str, CountingPublisher] = {}
        self._scan: dict[str, CountingPublisher] = {}
        self._summary: dict[str, CountingPublisher] = {}
        obstacle_map = world.obstacle_map()
        # A fleet's odometry is batched, not express: a step's odometry of every robot leaves in a few
        # batches, not one syscall per robot (a third less CPU per put; under a millisecond more latency).
        express = self.sim.solo
        for name in self.names:
            keys = self.keys.robot(name)
            self._odom[name] = shell.publisher(keys.odom, express=express)
            self._scan[name] = shell.publisher(keys.scan, express=express)
            if not self.sim.solo:  # a world of one's summary is its robot's
                self._summary[name] = shell.publisher(keys.run_summary, express=False)
            shell.serve(keys.obstacles, obstacle_map)
        # The summary is put once, so it must not be dropped on a congested link; and it answers queries
        # once the run is over, for a subscriber that missed the put (the Rerun bridge asks on "finished").
        self._world_summary = shell.publisher(shell.keys.run_summary, express=False, block_when_congested=True)
        self._summary_payload: bytes | None = None
        shell.transport.serve(shell.keys.run_summary, lambda: self._summary_payload)
        shell.subscribe(self.keys.every("cmd_vel"), TWIST, self._on_command, keyed=True)
        shell.subscribe(self.keys.every("goal"), GOAL, self._on_target, keyed=True)
        shell.subscribe(self.keys.every("map_pose"), ODOMETRY, self._on_map_pose, keyed=True)
        self._step_targets: dict[str, Goal] = {}
        self._controllers: set[str] = set()
        self._gone: set[str] = set()  # robots whose controller's token was seen going down (until it is back)
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()
        self._joined = threading.Event()  # a service's token appeared: while priming, re-send odometry 0 now
        shell.transport.watch_tokens(self.keys.every(f"alive/{episode.controller}"), self._on_controller)
        shell.watch_alive(self._on_alive)
        if not self.sim.solo:  # each robot's own token too, so a one-robot tool at --ns fleet/r1 finds its sim
            for name in self.names:
                shell.transport.declare_token(self.keys.robot(name).alive(SERVICE))

    # -- inputs --------------------------------------------------------------
    def _on_command(self, key: str, command: Twist) -> None:
        name, topic = self.keys.split(key)
        inbox = self.inboxes.get(name) if name is not None and topic == "cmd_vel" else None
        if inbox is not None:
            inbox.offer(command)
            # A command answering our odometry is proof of life: the controller's token may reach us later
            # than its first command (another path through the network); only a token seen gone says no.
            with self._alive_lock:
                if name not in self._gone:
                    self._controllers.add(name)  # type: ignore[arg-type]

    def _on_target(self, key: str, target: Goal) -> None:
        name, topic = self.keys.split(key)
        inbox = self.targets.get(name) if name is not None and topic == "goal" else None
        if inbox is not None:
            inbox.offer(target)

    def _on_map_pose(self, key: str, pose: Odometry) -> None:
        """A localizer's pose on the map: measured against the truth at its stamp (the summary's
        localization error)."""
        name, topic = self.keys.split(key)
        robot = self.sim.robots.get(name) if name is not None and topic == "map_pose" else None
        if robot is not None:
            robot.pose_errors.note_map_pose(pose)

    def _on_controller(self, key: str, alive: bool) -> None:
        name = self.keys.robot_of(key)
        if name not in self.inboxes:
            return
        with self._alive_lock:
            (self._controllers.add if alive else self._controllers.discard)(name)  # type: ignore[arg-type]
            (self._gone.discard if alive else self._gone.add)(name)  # type: ignore[arg-type]
        if not alive:
            self.shell.log.warning("the controller of %s is gone: stopping it", name or "the robot")

    def _on_alive(self, service: str, alive: bool) -> None:
        with self._alive_lock:
            joined = alive and service not in self._alive and service != SERVICE
            (self._alive.add if alive else self._alive.discard)(service)
        if joined:
            self._joined.set()

    # -- outputs -------------------------------------------------------------
    def _publish(self, names: list[str] | None = None) -> None:
        """Each robot's scan (when its lidar fires) then odometry at the current step; ``names``: only those."""
        scans = self.sim.scans()
        now = time.perf_counter()
        for name, odom in self.sim.odometry().items():
            if names is not None and name not in names:
                continue
            if name in scans:
                self._scan[name].put(scans[name])
            self.inboxes[name].odom_published(odom.stamp, now)
            self._odom[name].put(odom)
        self.shell.note_stamp(self.sim.stamp)

    def _commands(self, take: dict[str, Twist | None]) -> dict[str, Twist | None]:
        """Commands of robots whose controller is alive; the others lose theirs (they decelerate to a stop)."""
        with self._alive_lock:
            alive = set(self._controllers)
        for name in self.names:
            if name not in alive:
                self.sim.robots[name].drop_command()
                take[name] = None
        return take

    # -- the episode -----------------------------------------------------------
    def _await(self, stamp: float, names: list[str], timeout_s: float) -> dict[str, Twist | None]:
        """Lockstep: each named robot's command answering ``stamp`` (None for those not in within the
        timeout), and its navigator's target decided at ``stamp`` (kept in :attr:`_step_targets`; a robot
        without one is late too)."""
        deadline = time.perf_counter() + timeout_s
        answers = {n: self.inboxes[n].wait_for(stamp, max(0.0, deadline - time.perf_counter())) for n in names}
        for n in names:
            target = self.targets[n].wait_for(stamp, max(0.0, deadline - time.perf_counter()))
            if target is None:
                answers[n] = None
            else:
                self._step_targets[n] = target
        return answers

    def _lockstep_answers(self) -> dict[str, Twist | None]:
        """Every running robot's answer to the current odometry, re-sending the odometry of the late."""
        stamp, running = self.sim.stamp, self.sim.running
        answers = self._await(stamp, running, self.episode.lockstep_timeout_s)
        while not self.shell.stop_event.is_set():
            late = [n for n, a in answers.items() if a is None]
            if not late:
                break
            self.lockstep_timeouts += 1
            self.shell.log.warning("no cmd_vel or goal of %s for odom %.2f: re-sending", ", ".join(late[:5]), stamp)
            self._publish(late)
            answers.update(self._await(stamp, late, self.episode.lockstep_timeout_s))
        return answers

    def _taken_targets(self) -> dict[str, Goal]:
        """The targets decided at this step (lockstep), or the newest that came since the last step."""
        if self.episode.lockstep:
            taken, self._step_targets = self._step_targets, {}
            return taken
        return {name: t for name, inbox in self.targets.items() if (t := inbox.take_latest()) is not None}

    def prime(self) -> dict[str, Twist | None] | None:
        """Settle, wait for ``--wait-for`` services, re-send odometry 0 until every robot is answered: every
        ``PRIME_RESEND_S``, and at once when a service's token appears (it has just subscribed)."""
        shell, episode = self.shell, self.episode
        shell.set_state("waiting", f"waiting for cmd_vel answering odom 0 of {len(self.names)} robots")
        if shell.stop_event.wait(episode.settle_s):
            return None
        while not shell.stop_event.is_set():
            with self._alive_lock:
                missing = set(episode.wait_for) - self._alive
            if not missing:
                break
            shell.set_state("waiting", "waiting for " + ", ".join(sorted(missing)))
            shell.stop_event.wait(0.05)
        answers: dict[str, Twist | None] = {name: None for name in self.names}
        while not shell.stop_event.is_set():
            late = [n for n, a in answers.items() if a is None]
            if not late:
                return answers
            self._joined.clear()
            self._publish(late)
            resend_at = time.perf_counter() + PRIME_RESEND_S
            while late and time.perf_counter() < resend_at and not self._joined.is_set():
                if episode.lockstep:
                    answers.update(self._await(0.0, late, PRIME_POLL_S))
                else:
                    answers.update({n: self.inboxes[n].wait_for(0.0, PRIME_POLL_S) for n in late})
                late = [n for n in late if answers[n] is None]
        return None

    def run(self) -> RunSummary:
        shell, sim = self.shell, self.sim
        commands = self.prime()
        pacer = None
        started = time.perf_counter()
        if commands is None:
            sim.end_all("error", "stopped before the graph answered")
        else:
            shell.set_state("running", "lockstep" if self.episode.lockstep else f"real time x{self.episode.speed:g}")
            for inbox in self.inboxes.values():
                inbox.latencies.clear()  # priming round trips include start-up
            started = time.perf_counter()
            pacer = None if self.episode.lockstep else RealTimePacer(sim.config.period_s, self.episode.speed)
            while not shell.stop_event.is_set():
                sim.step(self._commands(commands), self._taken_targets())
                if sim.outcome is not None:
                    break
                self._publish()
                if pacer is None and commands:  # lockstep: the last answer's arrival → the next odometry
                    arrived = max(inbox.latest_arrival_s for inbox in self.inboxes.values())
                    self.shell.board.handler_times.record(time.perf_counter() - arrived)
                if pacer is not None:
                    pacer.wait_next()
                    commands = {name: inbox.take_latest() for name, inbox in self.inboxes.items()}
                else:
                    commands = self._lockstep_answers()
            if sim.outcome is None:
                sim.end_all("error", "stopped by signal")
        return sim.summary(
            wall_time_s=time.perf_counter() - started,
            clock="lockstep" if self.episode.lockstep else "realtime",
            speed=0.0 if self.episode.lockstep else self.episode.speed,
            latencies={name: inbox.latencies for name, inbox in self.inboxes.items()},
            lockstep_timeouts=self.lockstep_timeouts,
            overruns=pacer.overruns if pacer is not None else 0,
            pacing_lateness=pacer.lateness if pacer is not None else None,
        )

    def run_episode(self) -> RunSummary:
        """:meth:`run`, then every robot at rest in the published state and the summaries on the bus."""
        summary = self.run()
        for sim in self.sim.robots.values():
            sim.state.v = sim.state.omega = 0.0
        self._publish()
        for name, own in (summary.robots or {}).items():
            self._summary[name].put(own)
        self._summary_payload = encode(summary)  # served before "finished" says to ask
        self._world_summary.put(summary)
        self.shell.set_state("finished", f"outcome {summary.outcome}")
        self.shell.log.info("episode over: %s", summary_to_json(msgspec.structs.replace(summary, robots=None)))
        return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_argument(parser, default=DEFAULT_SCENARIO)
    add_clock_arguments(parser)
    add_struct_arguments(parser, SimConfig)
    parser.add_argument(
        "--lockstep-timeout-s",
        type=positive_float,
        default=0.5,
        metavar="S",
        help="wall seconds to wait for a cmd_vel before re-sending odom (default 0.5)",
    )
    parser.add_argument(
        "--settle-s",
        type=float_in(0.0, 60.0),
        default=0.0,
        metavar="S",
        help="wall seconds to wait before the first odometry (default 0: it is re-sent until answered)",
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
        metavar="SERVICE",
        help="service whose liveliness the robot's motion depends on (default lyapunov)",
    )
    add_time_limit_argument(parser)
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the run summary JSON here")
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_world(args.scenario)
        args.ns = world_namespace(scenario, args.ns)  # a fleet's keys: <ns>/<robot>/..., ns "fleet" unless given
        options = options_from_args(args, identity=SERVICE)
        keys = Keys(args.ns)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav sim: {exc}", file=sys.stderr)
        return 2
    with ServiceShell.connect(SERVICE, options, keys) as shell:
        shell.install_signal_handlers()
        config, episode = struct_from_args(SimConfig, args), EpisodeSettings.from_args(args)
        service = SimService(shell, scenario, config, episode)
        shell.start_status()
        summary = service.run_episode()
        if args.summary is not None:
            write_summary(args.summary, summary)
        time.sleep(0.2)  # let the summary and final odometry leave before the session closes
    return shell.signals.exit_status(0 if summary.outcome == "reached" else 1)
