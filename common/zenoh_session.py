"""The one place a Zenoh config is built, from the same flags on every command.

Modelled on zenoh-python's examples' ``common.py``: ``--mode``, ``--connect``,
``--listen``, ``--config FILE``, ``--cfg KEY:JSON5`` and ``--scouting``.

Topology (docs/contract/keys-and-messages.md): one router per deployment is the rendezvous point.
Services are ``peer`` sessions with gossip scouting, so after meeting through
the router they link to each other directly; ``--mode client`` routes all
traffic through the router. Multicast scouting is off unless ``--scouting``
is given, whatever a config file says, and every listener defaults to
127.0.0.1 rather than zenoh's all-interfaces default.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from .keys import DEFAULT_NAMESPACE, validate_namespace
from .security import SecurityError, router_access_control, tls_settings

DEFAULT_ROUTER_PORT = 7447
DEFAULT_ROUTER_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"
#: Environment variable naming the router endpoint(s), comma-separated (used by compose).
ROUTER_ENV = "APFNAV_ROUTER"
NAMESPACE_ENV = "APFNAV_NS"
SECURE_ENV = "APFNAV_SECURE_DIR"
MODES = ("peer", "client", "router")


class ConfigError(ValueError):
    """A connection flag or config file that cannot be used."""


@dataclass(frozen=True)
class ConnectionOptions:
    """Everything that decides how a process joins the Zenoh network."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    multicast_scouting: bool = False
    gossip: bool = True
    extra: tuple[tuple[str, str], ...] = field(default_factory=tuple)
    #: Secure profile (common/security.py): folder with ca.pem and <identity>.pem/.key.
    secure_dir: Path | None = None
    identity: str = "operator"
    namespace: str = DEFAULT_NAMESPACE
    #: How long open() waits for the router: -1 forever (services), or a bound (health checks, tools).
    connect_timeout_ms: int = -1

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"--mode must be one of {', '.join(MODES)}, not {self.mode!r}")
        for endpoint in (*self.connect, *self.listen):
            _check_endpoint(endpoint)


def _check_endpoint(endpoint: str) -> None:
    proto, sep, address = endpoint.partition("/")
    if not sep or not proto or not address or ":" not in address:
        raise ConfigError(f"endpoint {endpoint!r} is not of the form PROTO/HOST:PORT (e.g. {DEFAULT_ROUTER_ENDPOINT})")


def add_connection_args(parser: argparse.ArgumentParser, *, default_mode: str = "peer") -> None:
    """Add the shared Zenoh connection flags (and ``--ns``) to ``parser``."""
    group = parser.add_argument_group("zenoh connection")
    group.add_argument("--mode", choices=MODES, default=default_mode, help=f"session mode (default {default_mode})")
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default ${ROUTER_ENV} or {DEFAULT_ROUTER_ENDPOINT})",
    )
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default: loopback only)",
    )
    group.add_argument("--config", type=Path, metavar="FILE", help="zenoh JSON5 config file applied first")
    group.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:JSON5",
        help="any zenoh config key, e.g. --cfg 'transport/unicast/max_links:2'",
    )
    group.add_argument(
        "--scouting",
        action="store_true",
        help="turn multicast scouting on (off by default: it sends UDP to 224.0.0.224)",
    )
    group.add_argument("--no-gossip", action="store_true", help="turn gossip scouting off")
    group.add_argument(
        "--secure",
        type=Path,
        default=os.environ.get(SECURE_ENV) or None,
        metavar="DIR",
        help=f"secure profile: mutual TLS with the certificates in DIR (apfnav certs DIR), access control "
        f"at the router; services become clients (default ${SECURE_ENV})",
    )
    group.add_argument("--identity", help="certificate to present in the secure profile (default: the command)")
    group.add_argument(
        "--ns",
        default=os.environ.get(NAMESPACE_ENV, DEFAULT_NAMESPACE),
        help=f"key namespace prefix (default ${NAMESPACE_ENV} or {DEFAULT_NAMESPACE!r})",
    )


def given_router_endpoints(args: argparse.Namespace) -> tuple[str, ...]:
    """The router endpoints the user named: every ``--connect``, else ``$APFNAV_ROUTER`` (comma-separated)."""
    if args.connect:
        return tuple(args.connect)
    return tuple(e.strip() for e in os.environ.get(ROUTER_ENV, "").split(",") if e.strip())


def options_from_args(args: argparse.Namespace, identity: str = "operator") -> ConnectionOptions:
    """The :class:`ConnectionOptions` the shared flags describe; ``identity`` names the command's certificate."""
    validate_namespace(args.ns)
    secure = args.secure
    mode = args.mode
    if secure is not None and mode == "peer":
        mode = "client"  # peer-to-peer links would bypass the router's access control
    extra = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r} is not KEY:JSON5")
        extra.append((key, value))
    connect = tuple(args.connect)
    if not connect and mode != "router":
        default = DEFAULT_ROUTER_ENDPOINT.replace("tcp/", "tls/") if secure else DEFAULT_ROUTER_ENDPOINT
        connect = given_router_endpoints(args) or (default,)
    return ConnectionOptions(
        mode=mode,
        connect=connect,
        listen=tuple(args.listen),
        config_file=args.config,
        multicast_scouting=args.scouting,
        gossip=not args.no_gossip,
        extra=tuple(extra),
        secure_dir=secure,
        identity=args.identity or identity,
        namespace=args.ns,
    )


def connection_argv(options: ConnectionOptions) -> list[str]:
    """The shared flags that give a child process the same network as ``options`` (less listen and identity,
    which are each process's own)."""
    argv = ["--mode", options.mode, "--ns", options.namespace]
    for endpoint in options.connect:
        argv += ["--connect", endpoint]
    if options.config_file is not None:
        argv += ["--config", str(options.config_file)]
    for key, value in options.extra:
        argv += ["--cfg", f"{key}:{value}"]
    if options.multicast_scouting:
        argv.append("--scouting")
    if not options.gossip:
        argv.append("--no-gossip")
    if options.secure_dir is not None:
        argv += ["--secure", str(options.secure_dir)]
    return argv


def _default_listen(mode: str, secure: bool) -> tuple[str, ...]:
    if mode == "router":
        return (DEFAULT_ROUTER_ENDPOINT.replace("tcp/", "tls/") if secure else DEFAULT_ROUTER_ENDPOINT,)
    if mode == "peer":
        # Port 0: the OS picks one; gossip tells the other peers which.
        return ("tcp/127.0.0.1:0",)
    return ()


#: Batches Zenoh may queue per link at the loop's priority before it drops (its default is 2).
TX_QUEUE_BATCHES = 16


def build_config(options: ConnectionOptions) -> zenoh.Config:
    """A :class:`zenoh.Config` for ``options`` (the only Zenoh config builder in apfnav)."""
    if options.config_file is not None:
        try:
            config = zenoh.Config.from_file(str(options.config_file))
        except Exception as exc:  # zenoh raises its own ZError for unreadable or invalid files
            raise ConfigError(f"zenoh config {options.config_file}: {exc}") from None
    else:
        config = zenoh.Config()
    listen = options.listen or _default_listen(options.mode, options.secure_dir is not None)
    settings: list[tuple[str, str]] = [
        ("mode", json.dumps(options.mode)),
        ("scouting/gossip/enabled", json.dumps(options.gossip)),
        ("listen/endpoints", json.dumps(list(listen))),
        # Keep retrying a router that is not up yet (or restarts) instead of failing open().
        # open() waits for the router (retrying quickly) rather than failing, so
        # services may start in any order; lost links are re-established the same way.
        ("connect/exit_on_failure", "false" if options.connect_timeout_ms < 0 else "true"),
        ("connect/timeout_ms", str(options.connect_timeout_ms)),
        ("connect/retry", '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}'),
    ]
    if options.config_file is None:
        # The loop's keys go at interactive_high, each sample its own batch (express). Zenoh queues two
        # batches per priority and link and then drops (congestion control "drop"): a fleet's step is a
        # burst of one odometry, desired pose and command per robot, so the queue holds a step's worth.
        settings.append(("transport/link/tx/queue/size/interactive_high", str(TX_QUEUE_BATCHES)))
    if options.connect:
        settings.append(("connect/endpoints", json.dumps(list(options.connect))))
    if options.secure_dir is not None:
        try:
            settings.extend(
                (key, json.dumps(value)) for key, value in tls_settings(options.secure_dir, options.identity)
            )
        except SecurityError as exc:
            raise ConfigError(str(exc)) from None
        if options.mode == "router":
            settings.append(("access_control", json.dumps(router_access_control(options.namespace))))
    settings.extend(options.extra)
    # Last, so neither a config file nor --cfg can turn multicast on behind --scouting's back.
    settings.append(("scouting/multicast/enabled", json.dumps(options.multicast_scouting)))
    for key, value in settings:
        try:
            config.insert_json5(key, value)
        except Exception as exc:
            raise ConfigError(f"zenoh config key {key!r} = {value}: {exc}") from None
    return config


#: Where in Zenoh's Rust sources an error was raised (`` at /root/.cargo/.../orchestrator.rs:388.``): noise to a user.
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")


def session_error(options: ConnectionOptions, error: object) -> str:
    """What went wrong opening a session, for a person: no Rust internals, and an unreachable router named
    with what to do about it."""
    text = _RUST_LOCATION.sub("", str(error)).strip()
    if "Unable to connect to any of" in text:
        return no_router(options.connect)
    return f"cannot open a zenoh session ({options.mode}): {text}"


def no_router(endpoints: tuple[str, ...]) -> str:
    """The line saying no router answered at ``endpoints``, and what to do."""
    where = ", ".join(endpoints) or "the default endpoint"
    return f"no router at {where} (start one with apfnav router, or name it with --connect ENDPOINT)"


def open_session(options: ConnectionOptions) -> zenoh.Session:
    """Open a Zenoh session for ``options``; use it as a context manager. Raises :class:`ConfigError`
    with a one-line message (:func:`session_error`)."""
    zenoh.try_init_log_from_env()
    try:
        return zenoh.open(build_config(options))
    except Exception as exc:
        raise ConfigError(session_error(options, exc)) from None


def met_anyone(session: zenoh.Session) -> bool:
    """Whether the session is linked to a router or a peer now."""
    return bool(session.info.routers_zid() or session.info.peers_zid())


def wait_for_network(session: zenoh.Session, options: ConnectionOptions, timeout_s: float) -> None:
    """Wait until the session meets a router or a peer; :class:`ConfigError` naming the endpoints if it does
    not within ``timeout_s`` (a tool that would otherwise talk to nobody and say yes)."""
    deadline = time.monotonic() + timeout_s
    while not met_anyone(session):
        if time.monotonic() >= deadline:
            raise ConfigError(no_router(options.connect))
        time.sleep(0.05)


def has_subscriber(publisher: object) -> bool:
    """Whether a publisher has a subscriber now (a Zenoh publisher's matching status; True for a test
    double without one)."""
    status = getattr(publisher, "matching_status", None)
    return True if status is None else bool(status.matching)


def wait_matched(publishers: list, timeout_s: float) -> int:
    """Wait until every publisher has a subscriber, or ``timeout_s``; how many had one at the end.

    A new session's first puts reach only the subscribers it has heard of yet, so a tool that puts
    once waits for this first."""
    deadline = time.monotonic() + timeout_s
    while True:
        matched = sum(has_subscriber(p) for p in publishers)
        if matched == len(publishers) or time.monotonic() >= deadline:
            return matched
        time.sleep(0.02)
