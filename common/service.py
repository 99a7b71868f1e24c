"""The thin shell every service shares: session, liveliness, status, guarded subscriptions.

A service's own module only wires keys to its core; everything about staying
alive under bad input lives here once: payloads are decoded by one
:class:`~apfnav.common.codec.Codec` per key, a rejected payload is counted,
logged rate-limited and dropped, an exception in a handler is counted and
logged instead of killing the Zenoh callback thread, and SIGINT/SIGTERM end
the service cleanly (so ``docker compose down`` and the launcher are quick).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TypeVar

import msgspec

from .argtypes import positive_float, renamed
from .codec import Codec, InvalidMessageError, RateLimitedLog, encode
from .keys import Keys
from .messages import LatencyPercentiles, ServiceState, Status
from .scenario import WAFFLE_PI_RADIUS_M, Scenario, ScenarioError, load_scenario
from .settings import add_obstacle_arguments, add_profile_argument, add_struct_arguments
from .signals import StopSignals, wait_until_stopped
from .stats import percentiles_us
from .transport import Publisher, Transport, ZenohTransport
from .zenoh_session import (
    ConfigError,
    ConnectionOptions,
    add_connection_args,
    met_anyone,
    no_router,
    open_session,
    options_from_args,
)
from .zones import Zones

T = TypeVar("T")

LOG_LEVEL_ENV = "APFNAV_LOG"
STATUS_PERIOD_S = 1.0
#: How long a shell waits for its session to close before leaving it behind.
CLOSE_TIMEOUT_S = 3.0
#: Set when a session close was left behind (then the process must not wait for Zenoh's teardown).
CLOSE_HUNG = False


def exit_if_close_hung(status: int) -> None:
    """After a command returned ``status``: if a session close hung, end the process now (os._exit skips the
    interpreter teardown, which would wait on the same Zenoh threads), its output flushed first."""
    if CLOSE_HUNG:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)


def setup_logging(service: str) -> logging.Logger:
    """Log to stderr at the level named by ``$APFNAV_LOG`` (default INFO)."""
    level = os.environ.get(LOG_LEVEL_ENV, "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
    )
    return logging.getLogger(f"apfnav.{service}")


class HandlerTimes:
    """Arrival of a sample in a callback → the put of the answer it causes, per thread.

    The shell marks the arrival when a subscription callback starts; the first put made on that
    thread before the callback returns is its answer. Puts from other threads (a pacing loop, a
    status timer) are not answers and are not timed.
    """

    def __init__(self, keep: int = 4096) -> None:
        self._local = threading.local()
        self._samples_s: deque[float] = deque(maxlen=keep)

    def arrived(self) -> None:
        self._local.arrival = time.perf_counter()

    def done(self) -> None:
        self._local.arrival = None

    def answered(self) -> None:
        arrival = getattr(self._local, "arrival", None)
        if arrival is not None:
            self._samples_s.append(time.perf_counter() - arrival)
            self._local.arrival = None

    def record(self, seconds: float) -> None:
        """An answer made on another thread than its sample's (the sim steps on its own thread)."""
        self._samples_s.append(seconds)

    def percentiles(self) -> LatencyPercentiles | None:
        return percentiles_us(list(self._samples_s))


class AliveServices:
    """The services of a namespace whose liveliness tokens are up, and a wait for some of them."""

    def __init__(self, transport: Transport, keys: Keys) -> None:
        self._alive: set[str] = set()
        self._changed = threading.Condition()
        prefix = keys.alive("")
        transport.watch_tokens(keys.all_alive, lambda key, up: self._on_token(key.removeprefix(prefix), up))

    def _on_token(self, service: str, alive: bool) -> None:
        with self._changed:
            (self._alive.add if alive else self._alive.discard)(service)
            self._changed.notify_all()

    def wait_for(self, services: Iterable[str], timeout_s: float, stop: threading.Event | None = None) -> bool:
        """True once every named service is alive; False after ``timeout_s`` or once ``stop`` is set."""
        wanted, deadline = set(services), time.monotonic() + timeout_s
        with self._changed:
            while not wanted <= self._alive and time.monotonic() < deadline and not (stop and stop.is_set()):
                self._changed.wait(0.05)
            return wanted <= self._alive


class StatusBoard:
    """A service's counters and state, and the :class:`Status` message made of them (thread-safe)."""

    def __init__(self, service: str) -> None:
        self.service = service
        self.handler_times = HandlerTimes()
        self._lock = threading.Lock()
        self.received = 0
        self.rejected = 0
        self.published = 0
        self.last_error = ""
        self.last_stamp = 0.0
        self.state: ServiceState = "starting"
        self.detail = ""

    def count(self, *, received: int = 0, published: int = 0) -> None:
        with self._lock:
            self.received += received
            self.published += published

    def error(self, text: str, *, rejected: bool) -> None:
        """Note the last error; ``rejected``: it was an input that was dropped."""
        with self._lock:
            self.rejected += rejected
            self.last_error = text

    def update(self, state: ServiceState | None = None, detail: str | None = None) -> bool:
        """Set the state and/or detail; True when either changed."""
        with self._lock:
            changed = (state is not None and state != self.state) or (detail is not None and detail != self.detail)
            self.state = state or self.state
            self.detail = self.detail if detail is None else detail
        return changed

    def snapshot(self) -> Status:
        handler_us = self.handler_times.percentiles()
        with self._lock:
            return Status(
                service=self.service,
                state=self.state,
                received=self.received,
                rejected=self.rejected,
                published=self.published,
                last_error=self.last_error[:512],
                last_stamp=self.last_stamp,
                detail=self.detail[:512],
                handler_us=handler_us,
            )


class CountingPublisher:
    """A publisher that encodes messages and counts what it sent."""

    def __init__(self, board: StatusBoard, publisher: Publisher) -> None:
        self._board = board
        self._publisher = publisher

    def put(self, message: msgspec.Struct) -> None:
        self._publisher.put(encode(message))
        self._board.handler_times.answered()
        self._board.count(published=1)


class ServiceShell:
    """Liveliness token, status reporting and guarded subscriptions of one service, over a :class:`Transport`.

    :meth:`connect` opens one over Zenoh; tests hand it a
    :class:`~apfnav.common.transport.LoopbackTransport` instead.
    """

    def __init__(self, name: str, transport: Transport, keys: Keys) -> None:
        self.name = name
        self.keys = keys
        self.transport = transport
        self.log = setup_logging(name)
        self.board = StatusBoard(name)
        self.stop_event = threading.Event()
        self.endpoints: tuple[str, ...] = ()  # the routers it was told to connect to
        #: The stop signals; installed by :meth:`install_signal_handlers` (until then nothing stops it).
        self.signals = StopSignals(self.stop_event, lambda signum: self.log.info("signal %d: stopping", signum))
        self._rate_limited = RateLimitedLog(self.log)
        self._status_publisher = transport.publisher(keys.status(name), express=False)

    @classmethod
    def connect(cls, name: str, options: ConnectionOptions, keys: Keys) -> ServiceShell:
        """A shell on a new Zenoh session for ``options``."""
        log = setup_logging(name)
        log.info("connecting (%s mode) to %s", options.mode, ", ".join(options.connect) or "nothing")
        shell = cls(name, ZenohTransport(open_session(options)), keys)
        shell.endpoints = options.connect
        return shell

    # -- lifecycle -----------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM set the stop event (call from the main thread); ``signals.exit_status()``
        then tells the status the command ends with (128 + N after signal N)."""
        self.signals.install()

    def start_status(self, period_s: float = STATUS_PERIOD_S) -> None:
        """Declare the liveliness token, publish status now and every ``period_s`` until stopped.

        Called once the service's subscriptions exist, so "alive" means "listening".
        """
        self.transport.declare_token(self.keys.alive(self.name))
        self._publish_status()

        def _loop() -> None:
            while not self.stop_event.wait(period_s):
                self._publish_status()

        threading.Thread(target=_loop, name=f"{self.name}-status", daemon=True).start()

    def close(self) -> None:
        """Say "stopped" and close the session, waiting at most :data:`CLOSE_TIMEOUT_S` for it.

        Zenoh's close can deadlock with a callback that waits for the GIL (zenoh-python issue #434's
        kind); once in CI a service then outlived its 10 s stop grace. A close that does not return
        in time is left behind and :func:`exit_if_close_hung` ends the process at once afterwards,
        with its exit status, instead of hanging in the interpreter's teardown too.
        """
        global CLOSE_HUNG
        self.stop_event.set()

        def _close() -> None:
            try:
                self.set_state("stopped")
                self.transport.close()
            except Exception as exc:  # closing a session whose router is gone may raise; nothing to save
                self.log.debug("close: %s", exc)

        closing = threading.Thread(target=_close, name=f"{self.name}-close", daemon=True)
        closing.start()
        closing.join(CLOSE_TIMEOUT_S)
        if closing.is_alive():
            CLOSE_HUNG = True
            self.log.warning("the Zenoh session did not close within %.0f s: exiting without it", CLOSE_TIMEOUT_S)

    def __enter__(self) -> ServiceShell:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- status --------------------------------------------------------------
    def _publish_status(self) -> None:
        try:
            self._status_publisher.put(encode(self.board.snapshot()))
        except Exception as exc:  # a closed session during shutdown
            self.log.debug("status put failed: %s", exc)

    def set_state(self, state: ServiceState, detail: str | None = None) -> None:
        if self.board.update(state, detail):
            self.log.info("state %s%s", state, f": {detail}" if detail else "")
            self._publish_status()

    def note_stamp(self, stamp: float) -> None:
        self.board.last_stamp = stamp

    def _reject(self, key: str, reason: str) -> None:
        """Count and log (rate-limited) a payload or message that was dropped."""
        self.board.error(f"{key}: {reason}", rejected=True)
        self._rate_limited.warning(key, f"rejected on {key}: {reason}")

    # -- pub/sub -------------------------------------------------------------
    def publisher(self, key: str, *, express: bool = True, block_when_congested: bool = False) -> CountingPublisher:
        """A publisher on ``key``; ``express`` sends at once instead of batching (lower latency);
        ``block_when_congested`` waits for room on a full link instead of dropping the sample."""
        publisher = self.transport.publisher(key, express=express, block_when_congested=block_when_congested)
        return CountingPublisher(self.board, publisher)

    def subscribe(self, key: str, codec: Codec[T], handler: Callable[..., None], *, keyed: bool = False) -> None:
        """Call ``handler(message)`` with each valid message on ``key``; count and drop the rest.

        ``keyed``: ``key`` may match many keys (``fleet/*/odom``), and ``handler(key, message)`` is told
        which one each message came on.
        """

        times = self.board.handler_times

        def _on_payload(sample_key: str, payload: bytes) -> None:
            times.arrived()
            self.board.count(received=1)
            try:
                message = codec.decode(payload)
            except InvalidMessageError as exc:
                self._reject(sample_key, str(exc))
            else:
                self.guarded(sample_key, (lambda m: handler(sample_key, m)) if keyed else handler, message)
            finally:
                times.done()

        self.transport.subscribe(key, _on_payload)

    def guarded(self, key: str, handler: Callable[[T], None], message: T) -> None:
        """``handler(message)``, counting (not raising) a rejection or a failure, as for a subscription."""
        try:
            handler(message)
        except InvalidMessageError as exc:  # valid encoding, invalid meaning (e.g. a backward stamp)
            self._reject(key, str(exc))
        except Exception as exc:  # never let one message kill the callback thread
            self.log.exception("handler for %s failed", key)
            self.board.error(f"{key}: {type(exc).__name__}: {exc}", rejected=False)

    def serve(self, key: str, message: msgspec.Struct) -> None:
        """Put ``message`` on ``key`` once and answer queries with it (late joiners): encoded once for both."""
        payload = encode(message)
        self.transport.serve(key, lambda: payload)
        self.transport.publisher(key, express=False).put(payload)
        self.board.count(published=1)

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(service, alive)`` as liveliness tokens appear (with history) and vanish."""
        prefix = self.keys.alive("")

        def _on_token(key: str, alive: bool) -> None:
            try:
                callback(key.removeprefix(prefix), alive)
            except Exception:
                self.log.exception("liveliness handler failed")

        self.transport.watch_tokens(self.keys.all_alive, _on_token)

    def fetch(self, key: str, codec: Codec[T], handler: Callable[[T], None]) -> None:
        """Query ``key`` on a thread of its own until a valid answer arrives (the publisher may start later),
        then handle it."""

        def _fetch() -> None:
            while not self.stop_event.is_set():
                value = self._query_once(key, codec)
                if value is not None:
                    self.guarded(key, handler, value)
                    return
                self.stop_event.wait(0.2)

        threading.Thread(target=_fetch, name=f"{self.name}-fetch", daemon=True).start()

    def _query_once(self, key: str, codec: Codec[T], timeout_s: float = 1.0) -> T | None:
        """The first valid reply of the queryables on ``key``, or None."""
        try:
            payloads = self.transport.query(key, timeout_s)
        except Exception as exc:
            self.log.warning("query %s failed: %s", key, exc)
            return None
        for payload in payloads:
            try:
                return codec.decode(payload)
            except InvalidMessageError as exc:
                self._reject(key, f"query reply: {exc}")
        return None


@dataclass(frozen=True)
class ServiceSetup:
    """What a planning/control service is started with, resolved and validated once."""

    options: ConnectionOptions
    keys: Keys
    scenario: Scenario | None
    robot_radius_m: float
    goal_tolerance_m: float


def zones_of(setup: ServiceSetup) -> Zones | None:
    """The keep-out and speed zones of the member's scenario (None without one)."""
    return Zones.of(setup.scenario) if setup.scenario is not None else None


def add_scenario_argument(parser: argparse.ArgumentParser, default: str | None = None, what: str = "") -> None:
    """The scenario, one spelling for every command: ``apfnav NAME SCENARIO`` (the former ``--scenario``
    still works, with a note)."""
    # The positional's SUPPRESS keeps an absent positional from overwriting a given --scenario.
    text = f"scenario file or shipped name (apfnav scenarios lists them){what}" + (
        f" (default {default})" if default else ""
    )
    parser.add_argument("scenario", nargs="?", default=argparse.SUPPRESS, metavar="SCENARIO", help=text)
    renamed(parser, "--scenario", "scenario", default=default)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """A planning member's scenario (goal, tolerance and body radius from it) and ``--robot-radius-m``."""
    add_scenario_argument(parser, what=": the goal, tolerance and robot radius come from it")
    parser.add_argument(
        "--robot-radius-m",
        dest="robot_radius",
        type=positive_float,
        metavar="X",
        help="body radius, m (default: the scenario's, or 0.22)",
    )
    renamed(parser, "--robot-radius", "--robot-radius-m")


def add_member_arguments(parser: argparse.ArgumentParser, settings: type[msgspec.Struct]) -> None:
    """A planning/control member's flags: scenario, profile, its own settings (generated from the Struct),
    the obstacle source, the connection."""
    add_scenario_arguments(parser)
    add_profile_argument(parser)
    add_struct_arguments(parser, settings, skip=("profile",))
    add_obstacle_arguments(parser)
    add_pose_argument(parser)
    add_connection_args(parser)


def add_pose_argument(parser: argparse.ArgumentParser) -> None:
    """``--localized``: take the robot's pose from ``<ns>/map_pose`` (``apfnav localize``), not ``<ns>/odom``."""
    parser.add_argument(
        "--localized",
        action="store_true",
        help="take the robot's pose on the map from <ns>/map_pose (apfnav localize) instead of <ns>/odom",
    )


def run_service(
    name: str,
    args: argparse.Namespace,
    build: Callable[[ServiceShell, ServiceSetup], object],
    before_close: Callable[[ServiceShell], None] | None = None,
) -> int:
    """Resolve flags (exit 2 on bad input), open the shell, ``build`` the service, run until a signal.

    ``before_close`` runs after the signal, while the session is still open (a last message out).
    """
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        radius = args.robot_radius or (scenario.robot_radius if scenario else WAFFLE_PI_RADIUS_M)
        if not 0.0 < radius < 100.0:
            raise ValueError(f"--robot-radius-m {radius} must be in (0, 100) m")
        setup = ServiceSetup(
            options=options_from_args(args, identity=name),
            keys=Keys(args.ns, localized=getattr(args, "localized", False)),
            scenario=scenario,
            robot_radius_m=radius,
            goal_tolerance_m=scenario.goal_tolerance_m if scenario else 0.05,
        )
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav {name}: {exc}", file=sys.stderr)
        return 2
    with ServiceShell.connect(name, setup.options, setup.keys) as shell:
        shell.install_signal_handlers()
        build(shell, setup)
        shell.start_status()
        threading.Thread(target=_warn_while_alone, args=(shell,), name=f"{name}-alone", daemon=True).start()
        wait_until_stopped(shell.stop_event)
        if before_close is not None:
            before_close(shell)
    return shell.signals.exit_status()


#: How long a service may be linked to nobody before it says so (it keeps trying).
ALONE_WARNING_S = 5.0


def alone(shell: ServiceShell) -> str | None:
    """Why ``shell`` hears nobody, when its session has met no router and no peer (None when it has):
    the routers it tries, named, and what to do."""
    session = getattr(shell.transport, "session", None)
    if session is None or met_anyone(session):
        return None
    return no_router(shell.endpoints)


def _warn_while_alone(shell: ServiceShell) -> None:
    if not shell.stop_event.wait(ALONE_WARNING_S) and (reason := alone(shell)) is not None:
        shell.log.warning("%s; still trying", reason)


def heard_nothing(shell: ServiceShell, what: str) -> str:
    """The line a listening tool (record, bridge) ends with when nothing came: nobody to hear, or nothing
    published on ``what``."""
    return alone(shell) or f"nothing was published on {what}"
