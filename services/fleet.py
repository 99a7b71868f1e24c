"""One planner or controller process for many robots of a fleet (docs/contract/scenarios.md, "Fleets").

A fleet member process opens one session and, per topic, one wildcard subscription
(``fleet/*/odom``, ``fleet/*/desired_pose``, …) whose samples are told apart by the robot chunk of
their key. Each robot it serves gets the very service object a single robot runs
(:class:`~apfnav.services.apf.service.ApfService`,
:class:`~apfnav.services.lyapunov.service.LyapunovService`) built on a :class:`RobotShell`: the
shell API those services use, for that robot's keys, backed by the process's shared subscriptions.
So a robot of a fleet is planned and controlled exactly as a robot alone is.

Liveliness is per robot: the process declares ``fleet/<name>/alive/<service>`` for each robot it
serves (after that robot's subscriptions exist) besides its own token. A shard that dies takes
only its robots' tokens with it: their controllers hold them, the sim stops them, and a restarted
shard brings the tokens back. Which robots a process serves: ``--robots r1,r2``, ``--shard K/N``
(every N-th robot of the scenario from the K-th), or all.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from apfnav.common.codec import ODOMETRY, Codec
from apfnav.common.fleet import DEFAULT_FLEET_NAMESPACE, FleetKeys, FleetTable, choose_robots, parse_shard
from apfnav.common.keys import DEFAULT_NAMESPACE, Keys
from apfnav.common.messages import ServiceState
from apfnav.common.scenario import WAFFLE_PI_RADIUS_M, Fleet, Scenario, ScenarioError, load_world
from apfnav.common.service import CountingPublisher, ServiceSetup, ServiceShell
from apfnav.common.signals import wait_until_stopped
from apfnav.common.transport import Transport
from apfnav.common.zenoh_session import ConfigError, options_from_args

T = TypeVar("T")


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    """``--robots`` and ``--shard``: which robots of a fleet this process serves."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--robots",
        type=lambda text: [n.strip() for n in text.split(",") if n.strip()],
        metavar="R1,R2",
        help="serve these robots of the fleet (a fleet scenario, or goals from fleet/<name>/goal)",
    )
    group.add_argument("--shard", type=parse_shard, metavar="K/N", help="serve every N-th robot from the K-th")


def names_a_fleet(args: argparse.Namespace) -> bool:
    """The flags ask for fleet mode: ``--robots``/``--shard``, or a fleet scenario (a bad file: no; the
    one-robot path reports it)."""
    if getattr(args, "robots", None) or getattr(args, "shard", None):
        return True
    try:
        return bool(args.scenario) and not load_world(args.scenario).solo
    except ScenarioError:
        return False


def fleet_namespace(namespace: str) -> str:
    """A fleet's namespace: the one given, but ``fleet`` where only the one-robot default was left."""
    return DEFAULT_FLEET_NAMESPACE if namespace == DEFAULT_NAMESPACE else namespace


def world_namespace(world: Scenario | Fleet, namespace: str) -> str:
    """The namespace a world's keys go under: a world of one keeps the one given, a fleet
    :func:`fleet_namespace`."""
    return namespace if world.solo else fleet_namespace(namespace)


#: Topics every robot's keys carry the same value of (the one world's map): fetched once per process.
WORLD_TOPICS = frozenset({"obstacles"})


class FleetDispatch:
    """The process's shared subscriptions: one per topic, handed to the robots by their key."""

    def __init__(
        self, shell: ServiceShell, keys: FleetKeys, service: str, newest_only: frozenset[str] = frozenset()
    ) -> None:
        self.shell = shell
        self.keys = keys
        self.service = service
        self._lock = threading.Lock()
        # Topics whose robots' handlers see only each robot's newest message (see :meth:`_worker`).
        self._newest_only = newest_only
        self._pending: dict[tuple[str, str], object] = {}
        self._pending_ready = threading.Condition()
        if newest_only:
            threading.Thread(target=self._worker, name=f"{service}-newest", daemon=True).start()
        # topic -> robot -> handlers; topic -> handlers that see every robot's messages (name, message)
        self._handlers: dict[str, dict[str, list[Callable[[object], None]]]] = {}
        self._observers: dict[str, list[Callable[[str, object], None]]] = {}
        self._alive: dict[str, list[Callable[[str, bool], None]]] = {}
        self._fetched: dict[str, object] = {}
        self._fetch_waiting: dict[str, list[Callable[[object], None]]] = {}
        self._states: dict[str, tuple[ServiceState, str]] = {}
        self._robots: list[str] = []
        self._table: FleetTable | None = None

    def _subscription(self, topic: str, codec: Codec) -> None:
        if topic in self._handlers:
            return
        self._handlers[topic] = {}
        self._observers.setdefault(topic, [])

        newest_only = topic in self._newest_only

        def on_message(key: str, message: object) -> None:
            name, its_topic = self.keys.split(key)
            if name is None or its_topic != topic:
                return  # not a robot's key of this topic
            for observer in self._observers[topic]:
                observer(name, message)
            if newest_only:
                with self._pending_ready:
                    self._pending[(topic, name)] = message
                    self._pending_ready.notify()
                return
            for handler in self._handlers[topic].get(name, ()):
                handler(message)

        self.shell.subscribe(self.keys.every(topic), codec, on_message, keyed=True)

    def _worker(self) -> None:
        """Hands each robot's newest pending message to its handlers, on a thread of its own.

        The Zenoh thread only files a sample (a robot's newer one replaces its older); when a step's
        work for many robots takes longer than a period, an odometry already superseded is never
        planned for (the sim applies the newest command anyway), so the process cannot fall ever
        further behind. In lockstep nothing is superseded: the sim sends step k + 1 only once every
        robot has answered step k.
        """
        while not self.shell.stop_event.is_set():
            with self._pending_ready:
                while not self._pending and not self.shell.stop_event.is_set():
                    self._pending_ready.wait(0.5)
                batch, self._pending = self._pending, {}
            for (topic, name), message in batch.items():
                for handler in self._handlers.get(topic, {}).get(name, ()):
                    self.shell.guarded(f"{self.keys.robot(name).namespace}/{topic}", handler, message)

    def route(self, topic: str, codec: Codec[T], name: str, handler: Callable[[T], None]) -> None:
        with self._lock:
            self._subscription(topic, codec)
            self._handlers[topic].setdefault(name, []).append(handler)  # type: ignore[arg-type]

    def observe(self, topic: str, codec: Codec[T], observer: Callable[[str, T], None]) -> None:
        """``observer(name, message)`` for every robot's messages on ``topic``, before the robots' handlers."""
        with self._lock:
            self._subscription(topic, codec)
            self._observers[topic].append(observer)  # type: ignore[arg-type]

    def fleet_table(self, radius_m: float) -> FleetTable:
        """The process's one :class:`FleetTable` (made on first use), fed every robot's odometry before
        the robots' handlers see it: what each robot served here knows of the others."""
        with self._lock:
            made = self._table is None
            if made:
                self._table = FleetTable(radius_m)
            table = self._table
        if made:
            self.observe("odom", ODOMETRY, table.update)  # type: ignore[union-attr]
        return table  # type: ignore[return-value]

    def fetch(self, topic: str, codec: Codec[T], name: str, handler: Callable[[T], None]) -> None:
        """A late joiner's query. A world topic (:data:`WORLD_TOPICS`: the world is one) is queried once
        for the whole fleet and its first answer goes to every robot that asks; any other topic (a
        robot's target) is queried for that robot alone."""
        slot = topic if topic in WORLD_TOPICS else f"{name}/{topic}"
        with self._lock:
            if slot in self._fetched:
                value = self._fetched[slot]
            else:
                first = slot not in self._fetch_waiting
                self._fetch_waiting.setdefault(slot, []).append(handler)  # type: ignore[arg-type]
                if first:
                    self.shell.fetch(self.keys.robot(name).namespace + "/" + topic, codec, self._fetch_done(slot))
                return
        handler(value)  # type: ignore[arg-type]

    def _fetch_done(self, slot: str) -> Callable[[object], None]:
        def done(value: object) -> None:
            with self._lock:
                self._fetched[slot] = value
                waiting = self._fetch_waiting.pop(slot, [])
            for handler in waiting:
                handler(value)

        return done

    def watch_alive(self, name: str, callback: Callable[[str, bool], None]) -> None:
        with self._lock:
            first = not self._alive
            self._alive.setdefault(name, []).append(callback)
        if first:
            self.shell.transport.watch_tokens(self.keys.every("alive/*"), self._on_token)

    def _on_token(self, key: str, alive: bool) -> None:
        name, topic = self.keys.split(key)
        if name is None or not topic.startswith("alive/"):
            return
        for callback in self._alive.get(name, ()):
            try:
                callback(topic.removeprefix("alive/"), alive)
            except Exception:
                self.shell.log.exception("liveliness handler failed")

    def set_state(self, name: str, state: ServiceState, detail: str | None) -> None:
        """A robot's state; the process's status says how many robots are in each."""
        with self._lock:
            self._states[name] = (state, detail or "")
            counts = Counter(s for s, _ in self._states.values())
        overall: ServiceState = "running" if counts.get("running") else counts.most_common(1)[0][0]
        summary = ", ".join(f"{n} {state}" for state, n in counts.most_common())
        self.shell.set_state(overall, f"{len(self._robots)} robots: {summary}")

    def declare_robots(self, names: list[str]) -> None:
        """Each served robot's liveliness token (call once its service's subscriptions exist)."""
        self._robots = list(names)
        for name in names:
            self.shell.transport.declare_token(self.keys.robot(name).alive(self.service))


class RobotShell:
    """The :class:`~apfnav.common.service.ServiceShell` API one robot's service uses, for that robot's keys,
    over the fleet process's shared subscriptions."""

    def __init__(self, dispatch: FleetDispatch, name: str) -> None:
        self.dispatch = dispatch
        self.name = name
        self.keys: Keys = dispatch.keys.robot(name)
        shell = dispatch.shell
        self.log = shell.log
        self.board = shell.board
        self.stop_event = shell.stop_event
        self._prefix = self.keys.namespace + "/"

    @property
    def transport(self) -> Transport:
        """The process's one transport (what a member declares tokens and its own endpoints on)."""
        return self.dispatch.shell.transport

    def _topic(self, key: str) -> str:
        if not key.startswith(self._prefix):
            raise ValueError(f"{key} is not a key of robot {self.name}")
        return key.removeprefix(self._prefix)

    def publisher(self, key: str, *, express: bool = True, block_when_congested: bool = False) -> CountingPublisher:
        """A publisher on one of this robot's keys, batched whatever ``express`` says: the process answers
        a step's burst of many robots, and batches carry them in a few writes instead of one each."""
        del express
        return self.dispatch.shell.publisher(key, express=False, block_when_congested=block_when_congested)

    def subscribe(self, key: str, codec: Codec[T], handler: Callable[[T], None]) -> None:
        self.dispatch.route(self._topic(key), codec, self.name, handler)

    def fetch(self, key: str, codec: Codec[T], handler: Callable[[T], None]) -> None:
        self.dispatch.fetch(self._topic(key), codec, self.name, handler)

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        self.dispatch.watch_alive(self.name, callback)

    def set_state(self, state: ServiceState, detail: str | None = None) -> None:
        self.dispatch.set_state(self.name, state, detail)

    def note_stamp(self, stamp: float) -> None:
        self.dispatch.shell.note_stamp(stamp)


@dataclass(frozen=True)
class FleetMembers:
    """What a fleet member process serves: the fleet (if a scenario named one), its robots, their setups."""

    fleet: Fleet | None
    robots: list[str]
    setups: dict[str, ServiceSetup]
    process_name: str


def resolve_members(service: str, args: argparse.Namespace) -> FleetMembers:
    """The robots and their setups from the flags; ValueError/ScenarioError/ConfigError on bad input."""
    world = load_world(args.scenario) if args.scenario else None
    if world is not None and world.solo:
        raise ValueError(f"--robots/--shard need a fleet scenario; {args.scenario} has one robot")
    if world is None and not args.robots:
        raise ValueError("without a fleet scenario, name the robots with --robots")
    names = choose_robots(world.names if world else args.robots, args.robots, args.shard)
    args.ns = fleet_namespace(args.ns)
    keys = FleetKeys(args.ns)
    options = options_from_args(args, identity=service)
    setups = {}
    for name in names:
        member = world.member(name) if world else None
        radius = args.robot_radius or (member.robot_radius if member else WAFFLE_PI_RADIUS_M)
        tolerance = member.goal_tolerance_m if member else 0.05
        setups[name] = ServiceSetup(options, keys.robot(name), member, radius, tolerance)
    process = service if args.shard is None else f"{service}_{args.shard[0]}of{args.shard[1]}"
    return FleetMembers(world, names, setups, process)


def run_fleet_member(
    service: str,
    args: argparse.Namespace,
    build: Callable[[RobotShell, ServiceSetup, FleetDispatch], object],
    newest_only: frozenset[str] = frozenset(),
) -> int:
    """Resolve the robots (exit 2 on bad input), open one session, build each robot's service on its
    :class:`RobotShell`, declare the robots' tokens, run until a signal."""
    try:
        members = resolve_members(service, args)
    except (ScenarioError, ConfigError, ValueError, KeyError) as exc:
        print(f"apfnav {service}: {exc}", file=sys.stderr)
        return 2
    keys = FleetKeys(args.ns)
    first = next(iter(members.setups.values()))
    with ServiceShell.connect(members.process_name, first.options, Keys(keys.namespace)) as shell:
        shell.install_signal_handlers()
        dispatch = FleetDispatch(shell, keys, service, newest_only)
        for name, setup in members.setups.items():
            build(RobotShell(dispatch, name), setup, dispatch)
        dispatch.declare_robots(members.robots)
        shell.start_status()
        shell.log.info("serving %d robots: %s", len(members.robots), ", ".join(members.robots))
        wait_until_stopped(shell.stop_event)
    return shell.signals.exit_status()
