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
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import msgspec
import zenoh

from .codec import Codec, InvalidMessageError, RateLimitedLog, encode
from .keys import Keys
from .messages import Goal, ServiceState, Status
from .scenario import WAFFLE_PI_RADIUS_M, Scenario, ScenarioError, load_scenario
from .zenoh_session import ConfigError, ConnectionOptions, open_session, options_from_args

T = TypeVar("T")

LOG_LEVEL_ENV = "APFNAV_LOG"
STATUS_PERIOD_S = 1.0


def setup_logging(service: str) -> logging.Logger:
    """Log to stderr at the level named by ``$APFNAV_LOG`` (default INFO)."""
    level = os.environ.get(LOG_LEVEL_ENV, "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
    )
    return logging.getLogger(f"apfnav.{service}")


class CountingPublisher:
    """A Zenoh publisher that encodes messages and counts what it sent."""

    def __init__(self, shell: ServiceShell, publisher: zenoh.Publisher) -> None:
        self._shell = shell
        self._publisher = publisher

    def put(self, message: msgspec.Struct) -> None:
        self._publisher.put(encode(message))
        self._shell.count_published()


class ServiceShell:
    """Session, liveliness token, status reporting and guarded subscriptions of one service."""

    def __init__(self, name: str, options: ConnectionOptions, keys: Keys) -> None:
        self.name = name
        self.keys = keys
        self.log = setup_logging(name)
        self._rate_limited = RateLimitedLog(self.log)
        self._lock = threading.Lock()
        self.stop_event = threading.Event()
        self.received = 0
        self.rejected = 0
        self.published = 0
        self.last_error = ""
        self.last_stamp = 0.0
        self.state: ServiceState = "starting"
        self.detail = ""
        self._status_thread: threading.Thread | None = None
        self._entities: list[object] = []
        self.log.info("connecting (%s mode) to %s", options.mode, ", ".join(options.connect) or "nothing")
        self.session = open_session(options)
        self._status_publisher = self.session.declare_publisher(keys.status(name))
        self._token: zenoh.LivelinessToken | None = None

    # -- lifecycle -----------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM set the stop event (call from the main thread)."""

        def _stop(signum: int, _frame: object) -> None:
            self.log.info("signal %d: stopping", signum)
            self.stop_event.set()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)

    def start_status(self) -> None:
        """Declare the liveliness token, publish status now and every second until stopped.

        Called once the service's subscriptions exist, so "alive" means "listening".
        """
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        self.publish_status()

        def _loop() -> None:
            while not self.stop_event.wait(STATUS_PERIOD_S):
                self.publish_status()

        self._status_thread = threading.Thread(target=_loop, name=f"{self.name}-status", daemon=True)
        self._status_thread.start()

    def close(self) -> None:
        self.stop_event.set()
        try:
            self.set_state("stopped")
            for entity in self._entities:
                entity.undeclare()  # type: ignore[attr-defined]
            if self._token is not None:
                self._token.undeclare()
            self.session.close()
        except Exception as exc:  # closing a session whose router is gone may raise; nothing to save
            self.log.debug("close: %s", exc)

    def __enter__(self) -> ServiceShell:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- status --------------------------------------------------------------
    def status(self) -> Status:
        with self._lock:
            return Status(
                service=self.name,
                state=self.state,
                received=self.received,
                rejected=self.rejected,
                published=self.published,
                last_error=self.last_error[:512],
                last_stamp=self.last_stamp,
                detail=self.detail[:512],
            )

    def publish_status(self) -> None:
        try:
            self._status_publisher.put(encode(self.status()))
        except Exception as exc:  # a closed session during shutdown
            self.log.debug("status put failed: %s", exc)

    def set_state(self, state: ServiceState, detail: str | None = None) -> None:
        changed = state != self.state or (detail is not None and detail != self.detail)
        with self._lock:
            self.state = state
            if detail is not None:
                self.detail = detail
        if changed:
            self.log.info("state %s%s", state, f": {detail}" if detail else "")
            self.publish_status()

    def count_published(self) -> None:
        with self._lock:
            self.published += 1

    def note_stamp(self, stamp: float) -> None:
        self.last_stamp = stamp

    def reject(self, key: str, reason: str) -> None:
        """Count and log (rate-limited) a payload or message that was dropped."""
        with self._lock:
            self.rejected += 1
            self.last_error = f"{key}: {reason}"
        self._rate_limited.warning(key, f"rejected on {key}: {reason}")

    # -- pub/sub -------------------------------------------------------------
    def publisher(self, key: str, *, express: bool = True) -> CountingPublisher:
        """A publisher on ``key``; ``express`` sends at once instead of batching (lower latency)."""
        pub = self.session.declare_publisher(key, express=express, priority=zenoh.Priority.INTERACTIVE_HIGH)
        self._entities.append(pub)
        return CountingPublisher(self, pub)

    def subscribe(self, key: str, codec: Codec[T], handler: Callable[[T], None]) -> None:
        """Call ``handler`` with each valid message on ``key``; count and drop the rest."""

        def _on_sample(sample: zenoh.Sample) -> None:
            with self._lock:
                self.received += 1
            try:
                message = codec.decode(sample.payload.to_bytes())
            except InvalidMessageError as exc:
                self.reject(key, str(exc))
                return
            try:
                handler(message)
            except InvalidMessageError as exc:  # valid encoding, invalid meaning (e.g. a backward stamp)
                self.reject(key, str(exc))
            except Exception as exc:  # never let one message kill the callback thread
                self.log.exception("handler for %s failed", key)
                with self._lock:
                    self.last_error = f"{key}: {type(exc).__name__}: {exc}"

        self._entities.append(self.session.declare_subscriber(key, _on_sample))

    def query_latest(self, key: str, codec: Codec[T], timeout_s: float = 1.0) -> T | None:
        """Ask queryables on ``key`` for their value; the first valid reply, or None."""
        try:
            replies = self.session.get(key, timeout=timeout_s)
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    return codec.decode(reply.ok.payload.to_bytes())
                except InvalidMessageError as exc:
                    self.reject(key, f"query reply: {exc}")
        except Exception as exc:
            self.log.warning("query %s failed: %s", key, exc)
        return None

    def serve(self, key: str, payload_source: Callable[[], bytes | None]) -> None:
        """Answer queries on ``key`` with the current payload (for late joiners)."""

        def _on_query(query: zenoh.Query) -> None:
            payload = payload_source()
            if payload is not None:
                query.reply(key, payload)

        self._entities.append(self.session.declare_queryable(key, _on_query))

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(service, alive)`` as liveliness tokens appear (with history) and vanish."""
        prefix = self.keys.alive("")

        def _on_token(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr).removeprefix(prefix), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self.log.exception("liveliness handler failed")

        self._entities.append(
            self.session.liveliness().declare_subscriber(self.keys.all_alive, _on_token, history=True)
        )

    def fetch_in_background(self, key: str, codec: Codec[T], handler: Callable[[T], None]) -> threading.Thread:
        """Query ``key`` until a valid answer arrives (the publisher may start later), then handle it."""

        def _fetch() -> None:
            while not self.stop_event.is_set():
                value = self.query_latest(key, codec, timeout_s=1.0)
                if value is not None:
                    handler(value)
                    return
                self.stop_event.wait(0.2)

        thread = threading.Thread(target=_fetch, name=f"{self.name}-fetch", daemon=True)
        thread.start()
        return thread


@dataclass(frozen=True)
class ServiceSetup:
    """What a planning/control service is started with, resolved and validated once."""

    options: ConnectionOptions
    keys: Keys
    scenario: Scenario | None
    robot_radius_m: float
    goal_tolerance_m: float

    @property
    def goal(self) -> Goal | None:
        return self.scenario.goal_message() if self.scenario else None


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scenario`` (goal, tolerance and body radius from a scenario) and ``--robot-radius``."""
    parser.add_argument("--scenario", help="take the goal and robot radius from this scenario (file or name)")
    parser.add_argument("--robot-radius", type=float, help="body radius, m (default: the scenario's, or 0.22)")


def run_service(name: str, args: argparse.Namespace, build: Callable[[ServiceShell, ServiceSetup], object]) -> int:
    """Resolve flags (exit 2 on bad input), open the shell, ``build`` the service, run until a signal."""
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        radius = args.robot_radius or (scenario.robot_radius if scenario else WAFFLE_PI_RADIUS_M)
        if not 0.0 < radius < 100.0:
            raise ValueError(f"--robot-radius {radius} must be in (0, 100) m")
        setup = ServiceSetup(
            options=options_from_args(args, identity=name),
            keys=Keys(args.ns),
            scenario=scenario,
            robot_radius_m=radius,
            goal_tolerance_m=scenario.goal_tolerance_m if scenario else 0.05,
        )
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav {name}: {exc}", file=sys.stderr)
        return 2
    with ServiceShell(name, setup.options, setup.keys) as shell:
        shell.install_signal_handlers()
        build(shell, setup)
        shell.start_status()
        shell.stop_event.wait()
    return 0
