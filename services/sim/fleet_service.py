"""The sim's Zenoh shell for a fleet: one world, every robot's keys under ``<ns>/<name>/``.

Per robot it publishes ``odom`` and ``scan``, serves ``obstacles`` and takes ``cmd_vel`` (one wildcard
subscription for all), each exactly the single-robot contract, so a one-robot tool pointed at
``--ns fleet/r1`` works unchanged. A robot moves only while its own controller's token
(``<ns>/<name>/alive/<controller>``) is up.

Clocks as for one robot: real time steps every robot at once on absolute deadlines with its newest
command; lockstep publishes every robot's odometry k, waits until every robot still running has
answered k (re-sending the odometry of those that have not), then steps the fleet. Before the clock
starts, odometry 0 is re-sent until every robot has been answered. The fleet summary goes on
``<ns>/run/summary`` and each robot's own on ``<ns>/<name>/run/summary``.
"""

from __future__ import annotations

import threading
import time

import msgspec

from apfnav.common.clock import RealTimePacer
from apfnav.common.codec import TWIST
from apfnav.common.fleet import FleetKeys
from apfnav.common.messages import RunSummary, Twist, summary_to_json
from apfnav.common.scenario import Fleet
from apfnav.common.service import CountingPublisher, ServiceShell
from apfnav.services.sim.core import SimConfig
from apfnav.services.sim.fleet import FleetSim
from apfnav.services.sim.service import CommandInbox, EpisodeSettings


class FleetSimService:
    """Runs one episode of a fleet over a service shell (whose keys are the fleet's namespace)."""

    def __init__(self, shell: ServiceShell, fleet: Fleet, config: SimConfig, episode: EpisodeSettings) -> None:
        self.shell = shell
        if episode.time_limit_s is not None:
            fleet = msgspec.structs.replace(fleet, time_limit_s=episode.time_limit_s)
        self.sim = FleetSim(fleet, config)
        self.episode = episode
        self.keys = FleetKeys(shell.keys.namespace)
        self.names = self.sim.names
        self.inboxes = {name: CommandInbox() for name in self.names}
        self.lockstep_timeouts = 0
        self._odom: dict[str, CountingPublisher] = {}
        self._scan: dict[str, CountingPublisher] = {}
        self._summary: dict[str, CountingPublisher] = {}
        obstacle_map = fleet.obstacle_map()
        for name in self.names:
            keys = self.keys.robot(name)
            # Batched, not express: a step's odometry of every robot leaves in a few batches, not one
            # syscall per robot (a third less CPU per put; under a millisecond more latency).
            self._odom[name] = shell.publisher(keys.odom, express=False)
            self._scan[name] = shell.publisher(keys.scan, express=False)
            self._summary[name] = shell.publisher(keys.run_summary, express=False)
            shell.serve(keys.obstacles, obstacle_map)
        self._fleet_summary = shell.publisher(shell.keys.run_summary, express=False)
        shell.subscribe(self.keys.every("cmd_vel"), TWIST, self._on_command, keyed=True)
        self._controllers: set[str] = set()
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()
        shell.transport.watch_tokens(self.keys.every(f"alive/{episode.controller}"), self._on_controller)
        shell.watch_alive(self._on_alive)

    # -- inputs --------------------------------------------------------------
    def _on_command(self, key: str, command: Twist) -> None:
        name, topic = self.keys.split(key)
        inbox = self.inboxes.get(name) if name is not None and topic == "cmd_vel" else None
        if inbox is not None:
            inbox.offer(command)

    def _on_controller(self, key: str, alive: bool) -> None:
        name = self.keys.robot_of(key)
        if name not in self.inboxes:
            return
        with self._alive_lock:
            (self._controllers.add if alive else self._controllers.discard)(name)  # type: ignore[arg-type]
        if not alive:
            self.shell.log.warning("the controller of %s is gone: stopping it", name)

    def _on_alive(self, service: str, alive: bool) -> None:
        with self._alive_lock:
            (self._alive.add if alive else self._alive.discard)(service)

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
        """Lockstep: each named robot's command answering ``stamp`` (None for those not in within the timeout)."""
        deadline = time.perf_counter() + timeout_s
        return {n: self.inboxes[n].wait_for(stamp, max(0.0, deadline - time.perf_counter())) for n in names}

    def _lockstep_answers(self) -> dict[str, Twist | None]:
        """Every running robot's answer to the current odometry, re-sending the odometry of the late."""
        stamp, running = self.sim.stamp, self.sim.running
        answers = self._await(stamp, running, self.episode.lockstep_timeout_s)
        while not self.shell.stop_event.is_set():
            late = [n for n, a in answers.items() if a is None]
            if not late:
                break
            self.lockstep_timeouts += 1
            self.shell.log.warning("no cmd_vel of %s for odom %.2f: re-sending", ", ".join(late[:5]), stamp)
            self._publish(late)
            answers.update(self._await(stamp, late, self.episode.lockstep_timeout_s))
        return answers

    def prime(self) -> dict[str, Twist | None] | None:
        """Settle, wait for ``--wait-for`` services, re-send odometry 0 until every robot is answered."""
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
            self._publish(late)
            answers.update(self._await(0.0, late, 0.2))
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
                inbox.latencies_s.clear()  # priming round trips include start-up
            started = time.perf_counter()
            pacer = None if self.episode.lockstep else RealTimePacer(sim.config.period_s, self.episode.speed)
            while not shell.stop_event.is_set():
                sim.step(self._commands(commands))
                if sim.outcome is not None:
                    break
                self._publish()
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
            latencies_s={name: list(inbox.latencies_s) for name, inbox in self.inboxes.items()},
            lockstep_timeouts=self.lockstep_timeouts,
            overruns=pacer.overruns if pacer is not None else 0,
            pacing_lateness_s=pacer.lateness_s if pacer is not None else None,
        )

    def run_episode(self) -> RunSummary:
        """:meth:`run`, then every robot at rest in the published state and the summaries on the bus."""
        summary = self.run()
        for sim in self.sim.robots.values():
            sim.state.v = sim.state.omega = 0.0
        self._publish()
        for name, own in (summary.robots or {}).items():
            self._summary[name].put(own)
        self._fleet_summary.put(summary)
        self.shell.set_state("finished", f"outcome {summary.outcome}")
        self.shell.log.info("episode over: %s", summary_to_json(msgspec.structs.replace(summary, robots=None)))
        return summary
