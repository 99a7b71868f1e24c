"""``apfnav replay FILE.mcap``: a bag back onto the bus, with its timing, or step by step into a fresh graph.

Timed (default): every exact sample (see :mod:`apfnav.common.bag`) is put again on its key, moved to
``--ns``, at its recorded arrival time scaled by ``--speed`` (``--speed 0``: as fast as possible);
``--start-offset-s S`` skips the first S seconds, ``--loop`` starts again at the end. The recorded
obstacle map is also served to late queries, as the sim does. A progress bar on a terminal. Exit 1
when no subscriber heard any of it (naming the router, the replay's own when none was given).

``--lockstep`` (regression replay): starts a fresh ``apfnav apf`` and ``apfnav lyapunov`` from the one
graph factory, with the bag's scenario and the planner/controller flags given here (``--k-rep 0.4``
to try a gain), feeds them the recorded goal, map, scans and odometry one step at a time, and
compares every desired pose and command they answer with the recorded ones, byte for byte. Exit 0
when all are identical, 1 at the first difference (the step, its time, the fields that differ), 2 on
bad input; a signal ends it with 128 + N.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import msgspec

from apfnav.common.argtypes import float_in, renamed
from apfnav.common.bag import Bag, BagError, BagMessage, chosen, in_order, read_bag, remap, select
from apfnav.common.codec import DESIRED_POSE, GOAL, ODOMETRY, SCAN, TWIST, InvalidMessageError, codec_for_key, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Twist
from apfnav.common.processes import ProcessGroup
from apfnav.common.scenario import ScenarioError, parse_world
from apfnav.common.service import LOG_LEVEL_ENV, AliveServices
from apfnav.common.signals import StopSignals
from apfnav.common.transport import Publisher, ZenohTransport
from apfnav.common.zenoh_session import (
    ConfigError,
    ConnectionOptions,
    add_connection_args,
    connection_argv,
    given_router_endpoints,
    has_subscriber,
    open_session,
    options_from_args,
    wait_matched,
)
from apfnav.services.graph import add_settings_arguments, settings_from_args
from apfnav.tools.launch import start_graph, start_router
from apfnav.tools.progress import ProgressBar, aligned

EXIT_IDENTICAL, EXIT_DIFFERENT, EXIT_BAD_INPUT = 0, 1, 2
EXIT_NOBODY = 1  # a timed replay that reached no subscriber
NON_NEGATIVE = float_in(0.0, 1e9)
#: How long a step waits for the fresh graph's answer before the replay calls it missing.
ANSWER_TIMEOUT_S = 10.0
#: Without an answer this soon the step is sent again, as the sim re-sends odometry (a sample put before
#: Zenoh has routed a new subscriber is lost; the services answer a re-send from their answer cache).
RESEND_AFTER_S = 0.25
#: How long a timed replay waits for its keys' subscribers to be known before the first put.
MATCH_TIMEOUT_S = 2.0
#: How often (puts) a timed replay checks whether anyone subscribes.
HEARD_EVERY = 200


def schedule(
    messages: Iterable[BagMessage], rate: float, start_offset_s: float = 0.0
) -> Iterator[tuple[float, BagMessage]]:
    """(seconds after the replay starts, message) for the messages from ``start_offset_s`` on (after the
    first), as they come; rate 0: all at 0."""
    origin_ns = None
    for m in messages:
        if origin_ns is None:
            origin_ns = m.log_time_ns + round(start_offset_s * 1e9)
        if m.log_time_ns >= origin_ns:
            yield ((m.log_time_ns - origin_ns) / 1e9 / rate if rate > 0 else 0.0, m)


#: What a regression replay feeds the fresh planner and controller, in recorded order.
STEP_TOPICS = ("goal", "scan", "odom")


def causal_order(topic: str, payload: bytes) -> tuple[float, int]:
    """Where a step message goes in a regression replay: (its step, scan 0 · odometry 1 · target 2); a
    target by the step it was decided at, the others by their stamp. An undecodable one goes last."""
    try:
        if topic == "goal":
            return GOAL.decode(payload).decided_s, 2
        return (SCAN if topic == "scan" else ODOMETRY).decode(payload).stamp, 0 if topic == "scan" else 1
    except InvalidMessageError:
        return math.inf, 3


def as_real_time(message: BagMessage) -> BagMessage:
    """A recorded target as a real-time one: in force from its decision on, no step waiting for it."""
    target = msgspec.structs.replace(GOAL.decode(message.payload), lockstep=False)
    return dataclasses.replace(message, payload=encode(target))


class Bus:
    """The replay's publishers on one transport, a publisher per key on first use; the map served too."""

    def __init__(self, transport: ZenohTransport, keys: Keys) -> None:
        self.transport = transport
        self.keys = keys
        self._publishers: dict[str, Publisher] = {}
        self._map: bytes | None = None
        self._puts = 0
        #: A subscriber had one of its keys at some check: the first wait, then every HEARD_EVERY puts.
        self.heard_any = False
        transport.serve(keys.obstacles, lambda: self._map)

    def wait_matched(self, keys: set[str], timeout_s: float) -> int:
        """Declare the publishers of ``keys`` and wait until each has a subscriber, or ``timeout_s``
        (:func:`wait_matched`: keys nobody subscribes to cost the timeout once). The number that had one."""
        matched = wait_matched([self._publisher(key) for key in keys], timeout_s)
        self.heard_any = self.heard_any or matched > 0
        return matched

    @property
    def heard(self) -> bool:
        """Whether any of the replay's publishers has a subscriber now."""
        return any(has_subscriber(p) for p in self._publishers.values())

    def _publisher(self, key: str) -> Publisher:
        if key not in self._publishers:  # every sample, as recorded: a full link delays the replay, never drops
            self._publishers[key] = self.transport.publisher(key, block_when_congested=True)
        return self._publishers[key]

    def put(self, key: str, payload: bytes) -> None:
        if key == self.keys.obstacles:
            self._map = payload
        self._publisher(key).put(payload)
        self._puts += 1
        if self._puts % HEARD_EVERY == 0 and not self.heard_any:
            self.heard_any = self.heard


def play(bus: Bus, plan: Iterable[tuple[float, BagMessage]], bag: Bag, stop: threading.Event, bar: ProgressBar) -> int:
    """Put every planned message at its time; the number put."""
    started = time.perf_counter()
    done = 0
    for due_s, message in plan:
        delay = due_s - (time.perf_counter() - started)
        if delay > 0 and stop.wait(delay):
            return done
        bus.put(remap(message.key, bag.namespace, bus.keys.namespace), message.payload)
        done += 1
        bar.show(done, f"t={due_s:.1f} s")
    return done


#: A message as the difference shows it: its fields (name → repr), or what stands in for it
#: ("nothing", "an invalid message (...)").
Shown = dict[str, str] | str


@dataclasses.dataclass(frozen=True)
class Difference:
    step: int
    stamp_s: float
    key: str
    recorded: Shown
    replayed: Shown

    def rows(self) -> list[tuple[str, str, str]]:
        """(field, recorded, replayed) for each field that differs; one row for a missing or invalid message."""
        if isinstance(self.recorded, str) or isinstance(self.replayed, str):

            def whole(shown: Shown) -> str:
                return shown if isinstance(shown, str) else ", ".join(f"{k}={v}" for k, v in shown.items())

            return [("message", whole(self.recorded), whole(self.replayed))]
        names = [*self.recorded, *(k for k in self.replayed if k not in self.recorded)]
        return [
            (name, self.recorded.get(name, "-"), self.replayed.get(name, "-"))
            for name in names
            if self.recorded.get(name) != self.replayed.get(name)
        ]

    @property
    def headline(self) -> str:
        return f"first difference at step {self.step} (t={self.stamp_s:.2f} s) on {self.key}"

    def table(self) -> list[str]:
        """The fields that differ, aligned under a header."""
        return aligned([("field", "recorded", "replayed"), *self.rows()], indent="  ")

    def __str__(self) -> str:
        return "\n".join([self.headline, *self.table()])


class AnswerCheck:
    """The recorded answers (desired pose and command) by odometry stamp, and the comparison with new ones."""

    OUTPUTS = ("desired_pose", "cmd_vel")

    def __init__(self, bag: Bag) -> None:
        namespace = bag.namespace or "robot"
        self.expected: dict[str, dict[float, bytes]] = {topic: {} for topic in self.OUTPUTS}
        for message in bag.messages():
            topic = message.key.removeprefix(namespace + "/")
            codec = codec_for_key(namespace, message.key)
            if topic in self.expected and codec is not None:
                stamp = answered_stamp(codec, message.payload)
                if stamp is not None:
                    self.expected[topic].setdefault(stamp, message.payload)

    def answered(self, stamp_s: float) -> bool:
        return all(stamp_s in self.expected[topic] for topic in self.OUTPUTS)

    def compare(self, step: int, stamp_s: float, topic: str, payload: bytes | None) -> Difference | None:
        recorded = self.expected[topic].get(stamp_s)
        if recorded == payload:
            return None
        codec = DESIRED_POSE if topic == "desired_pose" else TWIST
        return Difference(step, stamp_s, topic, describe(codec, recorded), describe(codec, payload))


def answered_stamp(codec, payload: bytes) -> float | None:  # noqa: ANN001 - any Codec
    """The odometry stamp a desired pose or command answers; None for garbage, and for a command that
    is no whole graph's answer (:attr:`~apfnav.common.messages.Twist.answers`: the controller held the
    robot while the planner was not up yet, and the sim re-sent that odometry)."""
    try:
        message = codec.decode(payload)
    except InvalidMessageError:
        return None
    return None if isinstance(message, Twist) and not message.answers else message.stamp


def describe(codec, payload: bytes | None) -> Shown:  # noqa: ANN001 - any Codec
    """A message's fields for a person, or what stands in for it."""
    if not payload:
        return "nothing"
    try:
        message = codec.decode(payload)
    except InvalidMessageError as exc:
        return f"an invalid message ({exc})"
    return {k: repr(v) for k, v in msgspec.structs.asdict(message).items() if k != "type"}


class Answers:
    """What the fresh graph publishes on the outputs, by stamp."""

    def __init__(self, transport: ZenohTransport, keys: Keys) -> None:
        self._got: dict[str, dict[float, bytes]] = {topic: {} for topic in AnswerCheck.OUTPUTS}
        self._changed = threading.Condition()
        for topic, codec in (("desired_pose", DESIRED_POSE), ("cmd_vel", TWIST)):
            transport.subscribe(f"{keys.namespace}/{topic}", self._handler(topic, codec))

    def _handler(self, topic: str, codec) -> Callable[[str, bytes], None]:  # noqa: ANN001 - any Codec
        def on_sample(_key: str, payload: bytes) -> None:
            stamp = answered_stamp(codec, payload)
            if stamp is None:
                return
            with self._changed:
                self._got[topic].setdefault(stamp, payload)
                self._changed.notify_all()

        return on_sample

    def wait(self, stamp_s: float, timeout_s: float) -> dict[str, bytes | None]:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not all(stamp_s in got for got in self._got.values()) and time.monotonic() < deadline:
                self._changed.wait(0.05)
            return {topic: got.get(stamp_s) for topic, got in self._got.items()}


class Lockstep:
    """One regression replay: a fresh planner and controller, fed a step at a time."""

    INPUTS = ("obstacles",)

    def __init__(self, bag: Bag, args: argparse.Namespace) -> None:
        if bag.scenario_toml is None:
            raise BagError("the bag has no scenario.toml (record with --scenario, or with apfnav run --bag)")
        try:
            world = parse_world(bag.scenario_toml, "the bag's scenario.toml", "toml")
        except ScenarioError as exc:
            raise BagError(str(exc)) from None
        if not world.solo:
            raise BagError(
                f"the regression replay runs one robot; this bag is a fleet's ({len(world.names)} robots): "
                "replay it onto the bus without --lockstep"
            )
        self.bag, self.args = bag, args
        self.check = AnswerCheck(bag)
        self.namespace = bag.namespace or "robot"

    def inputs(self) -> tuple[list[BagMessage], Iterator[BagMessage]]:
        """(map messages, then the navigator's targets, scans and odometry in causal order: scan k,
        odometry k, then the targets decided at k, which are in force from odometry k + 1; the bag's order
        among equals), the latter as they are read. A target is put as real time's (its ``lockstep`` off):
        no navigator answers the replayed steps. The recorder hears the sim and the navigator over
        different links, so a target decided at k may lie before odometry k in the bag; put so, odometry k
        would wait for a target that never comes."""
        topic = lambda m: m.key.removeprefix(self.namespace + "/")  # noqa: E731
        first = [m for m in self.bag.messages() if topic(m) in self.INPUTS]
        steps = (as_real_time(m) if topic(m) == "goal" else m for m in self.bag.messages() if topic(m) in STEP_TOPICS)
        return first, in_order(steps, key=lambda m: causal_order(topic(m), m.payload))

    @property
    def step_count(self) -> int:
        """How many step messages :meth:`inputs` hands out."""
        return sum(
            n for key, n in self.bag.exact_counts.items() if key.removeprefix(self.namespace + "/") in STEP_TOPICS
        )

    def run(self, group: ProcessGroup, options, scenario: Path) -> tuple[int, Difference | None]:  # noqa: ANN001
        keys = Keys(options.namespace)
        settings = settings_from_args(self.args, sim=False)
        start_graph(group, str(scenario), connection_argv(options), settings, members=("apf", "lyapunov"))
        with open_session(options) as session:
            transport = ZenohTransport(session)
            answers = Answers(transport, keys)
            bus = Bus(transport, keys)
            alive = AliveServices(transport, keys)
            if not alive.wait_for(("apf", "lyapunov"), 60.0):
                raise RuntimeError("the fresh apf and lyapunov did not come up")
            first, steps = self.inputs()
            for message in first:
                bus.put(remap(message.key, self.namespace, keys.namespace), message.payload)
            return self.feed(bus, answers, steps)

    def feed(self, bus: Bus, answers: Answers, steps: Iterable[BagMessage]) -> tuple[int, Difference | None]:
        bar = ProgressBar(self.step_count)
        compared = 0
        for done, message in enumerate(steps, 1):
            key = remap(message.key, self.namespace, bus.keys.namespace)
            bus.put(key, message.payload)
            bar.show(done)
            if not message.key.endswith("/odom"):
                continue
            stamp = ODOMETRY.decode(message.payload).stamp
            if not self.check.answered(stamp):
                continue  # the recording has no answer to this one (the last odometry of a run)
            got = answers.wait(stamp, RESEND_AFTER_S)
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            while None in got.values() and time.monotonic() < deadline:
                bus.put(key, message.payload)
                got = answers.wait(stamp, RESEND_AFTER_S)
            for topic in AnswerCheck.OUTPUTS:
                difference = self.check.compare(compared, stamp, topic, got[topic])
                if difference is not None:
                    bar.end()
                    return compared, difference
            compared += 1
        bar.end()
        return compared, None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE.mcap", help="a bag written by apfnav record")
    parser.add_argument(
        "--speed", type=NON_NEGATIVE, default=1.0, metavar="X", help="real-time factor (0: as fast as possible)"
    )
    renamed(parser, "--rate", "--speed")
    parser.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    parser.add_argument("--start-offset-s", type=NON_NEGATIVE, default=0.0, metavar="S", help="skip the first S s")
    renamed(parser, "--start-offset", "--start-offset-s")
    parser.add_argument("--keys", nargs="+", default=[], metavar="KEYEXPR", help="replay only these (recorded keys)")
    parser.add_argument("--exclude", nargs="+", default=[], metavar="KEYEXPR", help="never replay these")
    regression = parser.add_argument_group("regression replay (--lockstep)")
    regression.add_argument(
        "--lockstep", action="store_true", help="feed a fresh apf + lyapunov step by step and compare their answers"
    )
    add_settings_arguments(regression, sim=False)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        bag = read_bag(args.file)
        options = options_from_args(args)
        if not bag.count:
            raise BagError(f"{args.file}: no apfnav samples to replay (no exact channels)")

        def plan() -> Iterator[tuple[float, BagMessage]]:  # read from the file anew for each pass
            return schedule(select(bag.messages(), args.keys, args.exclude), args.speed, args.start_offset_s)

        if not args.lockstep and next(plan(), None) is None:
            raise BagError("nothing to replay (check --keys, --exclude and --start-offset)")
        lockstep = Lockstep(bag, args) if args.lockstep else None  # its refusals before anything starts
    except (BagError, ConfigError, ValueError) as exc:
        print(f"apfnav replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    env = dict(os.environ)
    env.setdefault(LOG_LEVEL_ENV, "WARNING")
    with ProcessGroup(env=env, stdout=sys.stderr.fileno()) as group:  # stdout: only the verdict
        own_router = None
        if not given_router_endpoints(args):
            own_router = start_router(group)
            options = dataclasses.replace(options, connect=(own_router.endpoint,))
        if lockstep is not None:
            try:
                return _lockstep(lockstep, bag, group, options)
            except KeyboardInterrupt:  # Ctrl-C mid-comparison: the group stops its processes on the way out
                return 128 + signal.SIGINT
        return _timed(bag, plan, args, options, own_router.endpoint if own_router else None)


def _lockstep(lockstep: Lockstep, bag: Bag, group: ProcessGroup, options) -> int:  # noqa: ANN001
    with tempfile.TemporaryDirectory(prefix="apfnav-replay-") as tmp:
        scenario = Path(tmp) / "scenario.toml"
        scenario.write_bytes(bag.scenario_toml or b"")
        try:
            compared, difference = lockstep.run(group, options, scenario)
        except (RuntimeError, ConfigError, BagError) as exc:
            print(f"apfnav replay: {exc}", file=sys.stderr)
            return EXIT_DIFFERENT
    if difference is not None:
        lines = [f"apfnav replay: {difference.headline}, {compared} steps identical before it", *difference.table()]
        print("\n".join(lines), flush=True)
        return EXIT_DIFFERENT
    print(f"apfnav replay: {compared} steps: desired poses and commands identical to the recording", flush=True)
    return EXIT_IDENTICAL


def _timed(
    bag: Bag,
    plan: Callable[[], Iterator[tuple[float, BagMessage]]],
    args: argparse.Namespace,
    options: ConnectionOptions,
    own_router: str | None,
) -> int:
    """Play ``plan()`` onto the bus; exit 1 when nobody subscribed to any replayed key all along
    (``own_router``: the endpoint of the router replay started itself, when none was named)."""
    signals = StopSignals().install()
    stop = signals.event
    total = 0
    chosen_keys = [key for key in bag.keys() if chosen(key, args.keys, args.exclude)]
    planned = sum(bag.exact_counts[key] for key in chosen_keys)
    if args.start_offset_s > 0.0:  # a pass that only counts: the bar's length
        planned = sum(1 for _ in plan())
    with open_session(options) as session:
        bus = Bus(ZenohTransport(session), Keys(options.namespace))
        bus.wait_matched({remap(key, bag.namespace, bus.keys.namespace) for key in chosen_keys}, MATCH_TIMEOUT_S)
        while not stop.is_set():
            bar = ProgressBar(planned)
            total += play(bus, plan(), bag, stop, bar)
            bar.end()
            if not args.loop:
                break
        stop.wait(0.5)  # let the last samples leave before the session closes
        heard = bus.heard_any or bus.heard
    if not heard:
        where = f"a router of its own ({own_router})" if own_router else ", ".join(options.connect)
        advice = ": name the stack's router with --connect ENDPOINT" if own_router else ""
        print(f"apfnav replay: nobody listened: {total} samples replayed onto {where}{advice}", file=sys.stderr)
        return EXIT_NOBODY
    print(f"apfnav replay: {total} samples replayed from {args.file}", file=sys.stderr, flush=True)
    return signals.exit_status()
