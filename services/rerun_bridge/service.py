"""``apfnav bridge``: subscribes to a robot's namespace on Zenoh and logs everything to Rerun.

It is an ordinary subscriber: it can join late (it queries the obstacle map)
and run on another machine; killing it never disturbs the robot. Zenoh
callbacks only enqueue; one worker thread converts and logs, and measures the
lag between a message's arrival and its logging (reported in its status and
on exit).

Once the run summary is logged its status detail says so (``logged the run
summary; ...``) for as long as that run is the last one, so whoever ends the
recording can wait for it. The sim puts its summary once, before its status
says ``finished`` (same session, same priority, so in that order): a
``finished`` with no summary before it means this bridge missed the put (it
joined after it, or the sample was dropped), and it then asks for the summary
once by a query on the summary key.

Sinks (any combination): ``--save FILE.rrd``, ``--spawn`` (native viewer),
``--viewer-connect URL`` (a running viewer; named so because ``--connect`` is
the Zenoh router flag on every apfnav command), ``--serve`` (gRPC + web viewer
bound to 127.0.0.1 unless ``--bind`` says otherwise).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import logging
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import rerun as rr

from apfnav.common.codec import (
    DESIRED_POSE,
    GOAL,
    NAVIGATION_FEEDBACK,
    OBSTACLE_MAP,
    ODOMETRY,
    ROUTE,
    RUN_SUMMARY,
    SCAN,
    STATUS,
    TRACKS,
    TWIST,
    InvalidMessageError,
)
from apfnav.common.fleet import FleetKeys
from apfnav.common.keys import Keys
from apfnav.common.messages import RunSummary, Status
from apfnav.common.processes import ProcessGroup, free_loopback_port, wait_for_port
from apfnav.common.scenario import SOLO, WAFFLE_PI_RADIUS_M, Fleet, Scenario, ScenarioError, load_world, parse_world
from apfnav.common.service import ServiceSetup, ServiceShell, add_scenario_arguments, heard_nothing, run_service
from apfnav.common.settings import PROFILES
from apfnav.common.signals import StopSignals, wait_until_stopped
from apfnav.common.stats import percentiles_us
from apfnav.common.transport import LoopbackBus, LoopbackTransport
from apfnav.common.world import MoverPaths
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.fleet import fleet_namespace
from apfnav.services.rerun_bridge.core import TIMELINE, BridgeCore, LogItem, blueprint, scenario_items

SERVICE = "rerun_bridge"
APPLICATION_ID = "apfnav"
#: The bridge's status detail starts with this once the run summary is logged (until another run starts).
SUMMARY_LOGGED = "logged the run summary"
#: The service that puts the run summary, and its states: running ones start a run, FINISHED follows its summary.
SIM_SERVICE = "sim"
RUN_STATES = frozenset({"starting", "waiting", "running"})
FINISHED = "finished"
#: How long the query for a missed run summary waits for an answer.
SUMMARY_QUERY_TIMEOUT_S = 2.0


def disable_rerun_analytics() -> None:
    """Rerun's analytics are on by default; apfnav turns them off before any viewer starts."""
    try:
        subprocess.run([rerun_executable(), "analytics", "disable"], capture_output=True, timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired):
        pass  # no rerun CLI: nothing that could send analytics either


def rerun_executable() -> str:
    """The ``rerun`` binary shipped in the rerun-sdk wheel (package ``rerun_cli``).

    The binary itself, not the ``bin/rerun`` Python wrapper: a signal sent to the
    wrapper's PID would leave the real server running.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).with_name("rerun")
        if binary.exists():
            return str(binary)
    return shutil.which("rerun") or "rerun"


def quiet_rust_env() -> dict[str, str]:
    """Rerun's own logging, for a user: warnings and errors only (its INFO lines repeat what apfnav says),
    and no colour codes unless stderr is a terminal."""
    env = {"RUST_LOG": os.environ.get("RUST_LOG", "warn")}
    if not sys.stderr.isatty():
        env["NO_COLOR"] = "1"
    return env


def web_viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    return f"http://{bind}:{web_port}/?url=rerun%2Bhttp://{bind}:{grpc_port}/proxy"


def serve_argv(bind: str, grpc_port: int, web_port: int, recording: Path | None = None) -> list[str]:
    """argv of a rerun gRPC + web-viewer server bound to ``bind`` (optionally serving a recording)."""
    argv = [
        rerun_executable(),
        "--serve-web",
        "--bind",
        bind,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        "--expect-data-soon",
    ]
    return argv + ([str(recording)] if recording is not None else [])


def start_server(
    group: ProcessGroup, bind: str, grpc_port: int | None, web_port: int | None, recording: Path | None = None
) -> tuple[str, str]:
    """Start a bound rerun server; return (gRPC proxy URL for the SDK, web viewer URL for a browser)."""
    disable_rerun_analytics()
    grpc_port = grpc_port or free_loopback_port()
    web_port = web_port or free_loopback_port()
    group.start("rerun-server", serve_argv(bind, grpc_port, web_port, recording), env=quiet_rust_env())
    if not (wait_for_port(bind, grpc_port, 30.0) and wait_for_port(bind, web_port, 30.0)):
        raise RuntimeError(f"rerun server did not listen on {bind}:{grpc_port}/{web_port}")
    return f"rerun+http://{bind}:{grpc_port}/proxy", web_viewer_url(bind, web_port, grpc_port)


class RerunBridge:
    """Zenoh → queue → one logging thread, for every robot of a world.

    ``cores``: one converter per robot. A world of one's robot is unnamed and its entities are logged as
    they are (``world/robot``, ``plots/v``); a fleet's robots each under their name (``world/robots/<name>/``,
    ``plots/<name>/``, ``events/<name>``), the world they share (obstacles, bounds, movers) once.
    """

    def __init__(self, shell: ServiceShell, cores: BridgeCore | dict[str, BridgeCore]) -> None:
        self.shell = shell
        self.cores = cores if isinstance(cores, dict) else {SOLO: cores}
        self.names = list(self.cores)
        self.first = self.names[0]
        self.core = self.cores[self.first]  # the world's own events (status, liveliness, the run summary)
        self.robots = FleetKeys(shell.keys.namespace, solo=self.names == [SOLO])
        self._map: object | None = None
        self._queue: queue.Queue[tuple[float, Callable[[], list[LogItem]], Callable[[], None] | None] | None] = (
            queue.Queue()
        )
        self.lags_s: list[float] = []
        self.logged = 0
        self.heard = False  # a message came from the bus that is not the bridge's own
        self._last_states: dict[str, str] = {}
        self._summary_lock = threading.Lock()
        self._last_summary: RunSummary | None = None  # the newest one taken (by subscription or by query)
        self._have_summary = False  # a summary came since the sim last said a run is on
        self._summary_in_recording = False  # worker thread: the status detail says SUMMARY_LOGGED
        self._subscribe()
        self._worker = threading.Thread(target=self._drain, name="rerun-logger", daemon=True)
        self._worker.start()

    @classmethod
    def of_world(cls, shell: ServiceShell, world: Scenario | Fleet | None, radius_m: float) -> RerunBridge:
        """A bridge for ``world``'s robots (None: one robot, its goal from the bus), each goal logged."""
        members = world.members() if world is not None else {SOLO: None}
        movers = MoverPaths.of(next(iter(members.values()))) if world is not None else None
        bridge = cls(shell, {name: BridgeCore(radius_m, movers) for name in members})
        for name, member in members.items():
            if member is not None:
                goal = member.goal_message()
                bridge.enqueue(lambda n=name, g=goal: bridge._for_robot(n, bridge.cores[n].on_goal(g)))
        if world is not None and world.solo:  # zones and a mission (a fleet's zones are the world's too)
            bridge.enqueue(lambda: bridge._for_robot(SOLO, scenario_items(world)))  # type: ignore[arg-type]
        return bridge

    def _subscribe(self) -> None:
        shell, robots = self.shell, self.robots
        handlers = {
            "goal": (GOAL, BridgeCore.on_goal),
            "odom": (ODOMETRY, BridgeCore.on_odom),
            "scan": (SCAN, BridgeCore.on_scan),
            "desired_pose": (DESIRED_POSE, BridgeCore.on_desired),
            "route": (ROUTE, BridgeCore.on_route),
            "tracks": (TRACKS, BridgeCore.on_tracks),
            "cmd_vel": (TWIST, BridgeCore.on_command),
            "navigate/feedback": (NAVIGATION_FEEDBACK, BridgeCore.on_feedback),
        }
        if not robots.solo:  # each robot's own summary; a world of one's is the world's (below)
            handlers["run/summary"] = (RUN_SUMMARY, BridgeCore.on_summary)
        for topic, (codec, convert) in handlers.items():
            shell.subscribe(robots.every(topic), codec, self._robot_handler(topic, convert), keyed=True)
        shell.subscribe(robots.every("obstacles"), OBSTACLE_MAP, self._on_map)
        shell.subscribe(shell.keys.run_summary, RUN_SUMMARY, self._on_summary)
        shell.subscribe(shell.keys.all_status, STATUS, self._on_status)
        shell.watch_alive(lambda service, alive: self.enqueue(lambda: self.core.on_alive(service, alive)))
        shell.fetch(robots.robot(self.first).obstacles, OBSTACLE_MAP, self._on_map)

    def _robot_handler(self, topic: str, convert: Callable) -> Callable[[str, object], None]:
        def handle(key: str, message: object) -> None:
            self.heard = True
            name, its_topic = self.robots.split(key)
            if name in self.cores and its_topic == topic:
                self.enqueue(lambda: self._for_robot(name, convert(self.cores[name], message)))

        return handle

    def _on_map(self, obstacle_map: object) -> None:
        """The world's map (a fleet's robots share it): every robot's clearance plot needs it, logged once."""
        self.heard = True
        if obstacle_map == self._map:
            return
        self._map = obstacle_map
        for name, core in self.cores.items():
            self.enqueue(lambda n=name, c=core: self._for_robot(n, c.on_obstacles(obstacle_map)))

    def _for_robot(self, name: str, items: list[LogItem]) -> list[LogItem]:
        if self.robots.solo:
            return items
        return [item for item in (fleet_entity(item, name, name == self.first) for item in items) if item]

    def enqueue(self, convert: Callable[[], list[LogItem]], after: Callable[[], None] | None = None) -> None:
        """Convert and log on the worker thread; then call ``after`` (also there)."""
        self._queue.put((time.perf_counter(), convert, after))

    def _on_summary(self, summary: RunSummary) -> None:
        """Log a run summary once, however it came (the put, or the answer to a query for a missed one)."""
        self.heard = True
        with self._summary_lock:
            self._have_summary = True
            if summary == self._last_summary:
                return
            self._last_summary = summary
        self.enqueue(lambda: self.core.on_summary(summary), after=self._summary_logged)

    def _summary_logged(self) -> None:
        # Said in the status at once, and kept there, so whoever ends the recording knows the run is in it.
        self._summary_in_recording = True
        self.shell.set_state("running", self._detail())

    def _run_started(self) -> None:
        if self._summary_in_recording:  # the last run's summary is no longer the news
            self._summary_in_recording = False
            self.shell.board.update(detail=self._detail())

    def _detail(self) -> str:
        """The status detail: the lag so far, after SUMMARY_LOGGED once the run summary is in the recording."""
        return f"{SUMMARY_LOGGED}; {self.lag_text()}" if self._summary_in_recording else self.lag_text()

    def _on_sim_state(self, state: str) -> None:
        """A run starts (a summary is due), or is over: then, without its summary, query for it."""
        with self._summary_lock:
            if state in RUN_STATES:
                self._have_summary = False
            missed = state == FINISHED and not self._have_summary
        if missed:
            self.shell.log.warning("the sim finished without a run summary reaching the bridge: querying for it")
            threading.Thread(target=self._query_summary, name=f"{SERVICE}-summary", daemon=True).start()

    def _query_summary(self) -> None:
        key = self.shell.keys.run_summary
        try:
            payloads = self.shell.transport.query(key, SUMMARY_QUERY_TIMEOUT_S)
        except Exception as exc:  # a session closing under it
            self.shell.log.warning("query %s failed: %s", key, exc)
            return
        for payload in payloads:
            try:
                summary = RUN_SUMMARY.decode(payload)
            except InvalidMessageError as exc:
                self.shell.board.error(f"{key}: query reply: {exc}", rejected=True)
                continue
            self.shell.guarded(key, self._on_summary, summary)
            return
        self.shell.log.warning("no answer to the query for the run summary: it is not in the recording")

    def _on_status(self, status: Status) -> None:
        if status.service != SERVICE:
            self.heard = True
        if status.service != SERVICE and self._last_states.get(status.service) != status.state:
            self._last_states[status.service] = status.state
            new_run = status.service == SIM_SERVICE and status.state in RUN_STATES
            self.enqueue(
                lambda: self.core.on_status_change(status.service, status.state, status.detail),
                after=self._run_started if new_run else None,
            )
            if status.service == SIM_SERVICE:
                self._on_sim_state(status.state)

    def _drain(self) -> None:
        while True:
            entry = self._queue.get()
            if entry is None:
                return
            arrived, convert, after = entry
            try:
                for item in convert():
                    if item.static:
                        rr.log(item.entity_path, item.archetype, static=True)
                    else:
                        rr.set_time(TIMELINE, duration=item.time_s or 0.0)
                        rr.log(item.entity_path, item.archetype)
                    self.logged += 1
                if after is not None:
                    after()
            except Exception:
                self.shell.log.exception("logging to rerun failed")
            self.lags_s.append(time.perf_counter() - arrived)
            if len(self.lags_s) % 250 == 0:
                self.shell.board.update(detail=self._detail())

    def lag_text(self) -> str:
        pct = percentiles_us(self.lags_s)
        if pct is None:
            return "nothing logged yet"
        return f"logged {self.logged} items; arrival→logged lag p50 {pct.p50} us, p99 {pct.p99} us, max {pct.max} us"

    def close(self) -> None:
        """Log what is queued, then flush the sinks."""
        self._queue.put(None)
        self._worker.join(timeout=30)
        rr.disconnect()


#: Entities of the one world a fleet shares: logged once, not per robot.
SHARED_ENTITIES = ("world/obstacles", "world/bounds", "world/movers")


def fleet_entity(item: LogItem, robot: str, first: bool) -> LogItem | None:
    """A robot's log item where a fleet's recording keeps it (None: a shared one another robot logs)."""
    path = item.entity_path
    if path.startswith(SHARED_ENTITIES):
        return item if first else None
    for prefix, fleet_prefix in (("world/", f"world/robots/{robot}/"), ("plots/", f"plots/{robot}/")):
        if path.startswith(prefix):
            return dataclasses.replace(item, entity_path=fleet_prefix + path.removeprefix(prefix))
    return dataclasses.replace(item, entity_path=f"{path}/{robot}")


def log_bag(bag_path: Path, sinks: list[object], robot_radius_m: float | None = None) -> RerunBridge:
    """Log a bag (:mod:`apfnav.common.bag`) through the same bridge as the live bus, as fast as it goes.

    The bag's samples are put in recorded order on an in-memory bus that the bridge subscribes to,
    so a bag and a live run become the same Rerun entities on the same sim-time timeline.
    """
    from apfnav.common.bag import read_bag  # the bag extra: only for --from

    bag = read_bag(bag_path)
    world = parse_world(bag.scenario_toml, f"{bag_path}:scenario.toml", "toml") if bag.scenario_toml else None
    rr.init(APPLICATION_ID, spawn=False)
    rr.set_sinks(*sinks)
    describe_recording(world.name if world is not None else None, None)
    bus = LoopbackBus()
    shell = ServiceShell(SERVICE, LoopbackTransport(bus), Keys(bag.namespace or "robot"))
    shell.log.setLevel(logging.WARNING)  # an offline conversion: its state changes are nobody's news
    radius = robot_radius_m or (world.robot_radius if world else WAFFLE_PI_RADIUS_M)
    bridge = RerunBridge.of_world(shell, world, radius)
    for message in bag.messages():
        bus.put(message.key, message.payload)
    shell.stop_event.set()  # ends the map fetch: the bag's map, if any, came as a sample
    bridge.close()
    return bridge


def open_sinks(args: argparse.Namespace, servers: ProcessGroup) -> list[object]:
    """The Rerun sinks the flags ask for (starting the viewer or the server they need)."""
    sinks: list[object] = []
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(args.save)))
    if args.spawn:
        disable_rerun_analytics()
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if args.viewer_connect:
        sinks.append(rr.GrpcSink(args.viewer_connect))
    if args.serve:
        grpc_url, web_url = start_server(servers, args.bind, args.grpc_port, args.web_port)
        sinks.append(rr.GrpcSink(grpc_url))
        print(f"apfnav bridge: web viewer at {web_url}", file=sys.stderr, flush=True)  # a notice: stdout is results
    return sinks


def describe_recording(scenario: str | None, profile: str | None) -> None:
    """Send the layout (:func:`~apfnav.services.rerun_bridge.core.blueprint`), name the recording after
    its scenario and store the profile as a property, so a report titles its figures with them
    (``apfnav report``)."""
    rr.send_blueprint(blueprint())
    if scenario is not None:
        rr.send_recording_name(scenario)
    if profile is not None:
        rr.send_property("apfnav", rr.AnyValues(profile=profile))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument(
        "--from", dest="from_bag", type=Path, metavar="FILE.mcap", help="log this bag instead of the live bus"
    )
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        help="the profile the graph runs, written into the recording for apfnav report (default: not said)",
    )
    sinks = parser.add_argument_group("rerun sinks")
    sinks.add_argument("--save", type=Path, metavar="FILE.rrd", help="record to this file")
    sinks.add_argument("--spawn", action="store_true", help="spawn the native viewer (needs a display)")
    sinks.add_argument("--viewer-connect", metavar="URL", help="stream to a running viewer (rerun+http://...)")
    sinks.add_argument("--serve", action="store_true", help="serve gRPC + the web viewer, print its URL")
    sinks.add_argument("--bind", default="127.0.0.1", help="address --serve binds to (default 127.0.0.1)")
    sinks.add_argument("--grpc-port", type=int, help="--serve gRPC port (default: a free one)")
    sinks.add_argument("--web-port", type=int, help="--serve web viewer port (default: a free one)")
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    if not (args.save or args.spawn or args.viewer_connect or args.serve):
        print("apfnav bridge: give at least one sink: --save, --spawn, --viewer-connect or --serve", file=sys.stderr)
        return 2
    servers = ProcessGroup(env=dict(os.environ))
    if args.from_bag is not None:
        return _from_bag(args, servers)
    bridge: RerunBridge | None = None

    def build(shell: ServiceShell, setup: ServiceSetup) -> RerunBridge:
        nonlocal bridge
        rr.init(APPLICATION_ID, spawn=False)
        sinks = open_sinks(args, servers)
        rr.set_sinks(*sinks)
        world = fleet if fleet is not None else setup.scenario
        describe_recording(world.name if world is not None else None, args.profile)
        radius = args.robot_radius or fleet.robot_radius if fleet is not None else setup.robot_radius_m
        bridge = RerunBridge.of_world(shell, world, radius)
        robots = f"{len(bridge.names)} robots " if fleet is not None else ""
        shell.set_state("running", f"logging {robots}to " + ", ".join(type(s).__name__ for s in sinks))
        return bridge

    silence: str | None = None

    def before_close(shell: ServiceShell) -> None:
        nonlocal silence
        if bridge is not None and not bridge.heard:  # asked while the session is open: did it meet anyone?
            silence = heard_nothing(shell, f"{shell.keys.namespace}/**")

    fleet = _fleet_of(args)
    try:
        status = run_service(SERVICE, args, build, before_close=before_close)
    finally:
        if bridge is not None:
            bridge.close()
            said = bridge.lag_text() if silence is None else f"nothing logged: {silence}"
            print(f"apfnav bridge: {said}", file=sys.stderr)
        servers.stop_all()
    return 1 if silence is not None else status


def _fleet_of(args: argparse.Namespace) -> Fleet | None:
    """The fleet ``--scenario`` names (its keys then under ``fleet`` unless ``--ns`` says otherwise), or None.
    The bridge's own setup is then the fleet namespace's, without a one-robot scenario."""
    try:
        world = load_world(args.scenario) if args.scenario else None
    except ScenarioError:
        return None  # run_service says what is wrong with it
    if world is None or world.solo:
        return None
    args.ns = fleet_namespace(args.ns)
    args.scenario = None
    return world  # type: ignore[return-value]


def _from_bag(args: argparse.Namespace, servers: ProcessGroup) -> int:
    try:
        from apfnav.common.bag import BagError
    except ImportError as exc:
        print(f"apfnav bridge: {exc}", file=sys.stderr)
        return 2
    try:
        with servers:
            bridge = log_bag(args.from_bag, open_sinks(args, servers), args.robot_radius)
            print(f"apfnav bridge: {args.from_bag}: {bridge.lag_text()}", file=sys.stderr, flush=True)
            if args.serve:  # the server has the data; it serves until Ctrl-C
                signals = StopSignals().install()
                print("apfnav bridge: serving the bag until Ctrl-C", file=sys.stderr, flush=True)
                wait_until_stopped(signals.event)
                return signals.exit_status()
    except (BagError, ScenarioError) as exc:
        print(f"apfnav bridge: {exc}", file=sys.stderr)
        return 2
    return 0
