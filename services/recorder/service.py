"""``apfnav record FILE.mcap``: every sample of a namespace into an MCAP bag (layout: :mod:`apfnav.common.bag`).

An ordinary subscriber, like the Rerun bridge: it can join late (it queries the obstacle map), run
on another host, and its death disturbs nothing. Zenoh callbacks only stamp the arrival and enqueue;
one writer thread writes, closing a chunk and flushing the file at least once a second, so after a
``kill -9`` everything up to the last second is recoverable (``apfnav recover``). SIGTERM/SIGINT
drain the queue and finish the file. A write error (a full disk) stops the recording with one
clear line and exit status 1; the graph never notices. A recording that got nothing ends with one
line saying why (no router answered, or nothing was published on its keys) and exit status 1.
"""

from __future__ import annotations

import argparse
import importlib.util
import queue
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from apfnav.common.bag import CHANNEL_FAMILIES, BagWriter, check_families
from apfnav.common.codec import OBSTACLE_MAP, encode
from apfnav.common.fleet import FleetKeys
from apfnav.common.messages import ObstacleMap
from apfnav.common.scenario import SOLO, ScenarioError, load_world, scenario_path
from apfnav.common.service import ServiceSetup, ServiceShell, add_scenario_arguments, heard_nothing, run_service
from apfnav.common.transport import key_matches
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.fleet import world_namespace

SERVICE = "recorder"
ROS2_HINT = "pip install 'apfnav[ros2]'"


def default_families() -> tuple[str, ...]:
    """Every channel family this install can write (the ROS 2 ones need the ros2 extra)."""
    ros = importlib.util.find_spec("rosbags") is not None
    return tuple(f for f in CHANNEL_FAMILIES if f != "ros2" or ros)


class Recorder:
    """Zenoh → queue → one writer thread → :class:`BagWriter`."""

    def __init__(
        self,
        shell: ServiceShell,
        writer: BagWriter,
        keys: list[str],
        exclude: list[str],
        robots: Iterable[str] = (SOLO,),
    ) -> None:
        """``robots``: the names of the world's robots (a fleet's, from its scenario): each one's map is
        queried when the recorder joined late."""
        self.shell = shell
        self.writer = writer
        self.exclude = exclude
        self.failure: str | None = None
        # (key, payload, arrival ns, came from a query rather than a put)
        self._queue: queue.Queue[tuple[str, bytes, int, bool] | None] = queue.Queue()
        self._seen: set[str] = set()
        self._own_status = shell.keys.status(shell.name)
        self.heard = False  # a sample came that is not the recorder's own status
        for key_expr in keys:
            shell.transport.subscribe(key_expr, self.on_sample)
        robot_keys = FleetKeys(shell.keys.namespace, solo=list(robots) == [SOLO])
        for name in robots:
            obstacles = robot_keys.robot(name).obstacles
            if any(key_matches(k, obstacles) for k in keys) and not any(key_matches(x, obstacles) for x in exclude):
                # Joined late: the map was put before.
                shell.fetch(obstacles, OBSTACLE_MAP, lambda m, key=obstacles: self.on_queried_map(key, m))
        self._worker = threading.Thread(target=self._drain, name="bag-writer", daemon=True)
        self._worker.start()

    def on_sample(self, key: str, payload: bytes) -> None:
        if key != self._own_status:
            self.heard = True
        if not any(key_matches(x, key) for x in self.exclude):
            self._queue.put((key, payload, time.time_ns(), False))

    def on_queried_map(self, key: str, obstacle_map: ObstacleMap) -> None:
        # msgspec encodes a decoded message to the bytes it came from: the map as the sim served it.
        self._queue.put((key, encode(obstacle_map), time.time_ns(), True))

    def _drain(self) -> None:
        while (entry := self._queue.get()) is not None:
            key, payload, arrived_ns, queried = entry
            if queried and key in self._seen:  # a query reply counts only if the put itself was missed
                continue
            self._seen.add(key)
            try:
                self.writer.write(key, payload, arrived_ns)
            except OSError as exc:
                self._fail(f"recording stopped after {self.writer.written} samples: cannot write ({exc})")
                return
            self.shell.board.count(received=1)
            if self.writer.written % 500 == 1:
                self.shell.board.update(detail=self.detail())

    def _fail(self, text: str) -> None:
        self.failure = text
        self.writer.abandon()
        self.shell.log.error("%s", text)
        self.shell.board.error(text, rejected=False)
        self.shell.set_state("error", text)
        self.shell.stop_event.set()

    def detail(self) -> str:
        undecodable = f", {self.writer.undecodable} undecodable" if self.writer.undecodable else ""
        return f"recorded {self.writer.written} samples{undecodable}"

    def close(self) -> None:
        """Write what is queued, then finish the file."""
        self._queue.put(None)
        self._worker.join(timeout=60)
        if self.failure is None:
            try:
                self.writer.close()
            except OSError as exc:
                self._fail(f"recording incomplete: cannot finish the file ({exc})")


def _families(text: str) -> tuple[str, ...]:
    try:
        return check_families(f.strip() for f in text.split(",") if f.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"channels {text!r}: {exc}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE.mcap", help="the bag to write (replaced if it exists)")
    parser.add_argument("--keys", nargs="+", default=[], metavar="KEYEXPR", help="record these (default <ns>/**)")
    parser.add_argument("--exclude", nargs="+", default=[], metavar="KEYEXPR", help="never record these")
    parser.add_argument(
        "--channels",
        type=_families,
        help="channel families: exact (msgpack, what replay reads), json, ros2 (default: all this install has)",
    )
    add_scenario_arguments(parser)  # --scenario: stored in the bag as scenario.toml
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    families = args.channels or default_families()
    if "ros2" in families and importlib.util.find_spec("rosbags") is None:
        print(f"apfnav record: the ros2 channels need the ros2 extra: {ROS2_HINT}", file=sys.stderr)
        return 2
    if args.channels is None and "ros2" not in families:
        print(f"apfnav record: no ROS 2 channels (for them: {ROS2_HINT})", file=sys.stderr)
    recorder: Recorder | None = None

    try:  # any world: the bag keeps its file; the service itself needs no goal or radius from it
        world = load_world(args.scenario) if args.scenario else None
    except ScenarioError as exc:
        print(f"apfnav record: {exc}", file=sys.stderr)
        return 2
    scenario_file, args.scenario = args.scenario, None
    if world is not None:
        args.ns = world_namespace(world, args.ns)

    def build(shell: ServiceShell, setup: ServiceSetup) -> Recorder:
        nonlocal recorder
        scenario = scenario_path(scenario_file).read_bytes() if scenario_file else None
        args.file.parent.mkdir(parents=True, exist_ok=True)
        writer = BagWriter(args.file, setup.keys.namespace, families, scenario)
        keys = args.keys or [f"{setup.keys.namespace}/**"]
        recorder = Recorder(shell, writer, keys, args.exclude, world.names if world is not None else (SOLO,))
        shell.set_state("running", f"recording to {args.file}")
        return recorder

    silence: str | None = None

    def before_close(shell: ServiceShell) -> None:
        nonlocal silence
        if recorder is not None:
            recorder.close()
            if not recorder.heard:  # asked while the session is open: did it meet anyone?
                silence = heard_nothing(shell, ", ".join(args.keys) or f"{shell.keys.namespace}/**")

    try:
        status = run_service(SERVICE, args, build, before_close=before_close)
    except OSError as exc:  # the file cannot be created at all
        print(f"apfnav record: cannot write {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    if recorder is None:
        return status
    if recorder.failure is not None:
        print(f"apfnav record: {recorder.failure}", file=sys.stderr)
        return 1
    if silence is not None:
        print(f"apfnav record: nothing recorded to {args.file}: {silence}", file=sys.stderr)
        return 1
    print(f"apfnav record: {recorder.detail()} to {args.file}", file=sys.stderr)
    return status
