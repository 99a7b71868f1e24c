"""Service shells without Zenoh: the real shells over the in-memory loopback bus, and their pieces."""

import math
import threading
import time

import msgspec
import pytest

from apfnav.common.codec import Codec, InvalidMessageError, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, Goal, Odometry, Status, Twist
from apfnav.common.scenario import load_scenario
from apfnav.common.security import router_access_control
from apfnav.common.service import ServiceShell
from apfnav.common.transport import LoopbackBus, key_matches
from apfnav.common.zones import Zones
from apfnav.services.apf.core import Planning
from apfnav.services.apf.service import ApfService
from apfnav.services.graph import GraphSettings, run_in_process
from apfnav.services.lyapunov.core import CollisionMonitor, CommandMatcher, Controller
from apfnav.services.lyapunov.service import LyapunovService
from apfnav.services.navigator.service import NavigatorService
from apfnav.services.sim.lidar import LidarModel
from apfnav.services.sim.service import CommandInbox, EpisodeSettings, SimService
from tests.envelope import motion_of

KEYS = Keys()


def shell_on(bus, name):
    return ServiceShell(name, bus.endpoint(), KEYS)


def graph_over_loopback(bus, scenario, settings=None):
    """Planner and controller shells, alive and listening, then the sim shell (which puts the map)."""
    settings = settings or GraphSettings()
    apf_shell, lyap_shell, nav_shell = shell_on(bus, "apf"), shell_on(bus, "lyapunov"), shell_on(bus, "navigator")
    r, tol = scenario.robot_radius, scenario.goal_tolerance_m
    source, zones = settings.obstacle_source, Zones.of(scenario)
    ApfService(apf_shell, Planning(settings.planner.planner(r, tol), source, scenario.workspace, zones=zones))
    LyapunovService(lyap_shell, settings.controller.controller(r, zones), "apf", source)
    NavigatorService(nav_shell, scenario, "", radius_m=r, lockstep=True)
    for shell in (apf_shell, lyap_shell, nav_shell):
        shell.start_status(period_s=3600)
    sim_shell = shell_on(bus, "sim")
    sim = SimService(sim_shell, scenario, settings.sim, EpisodeSettings(lockstep=True, settle_s=0.0))
    sim_shell.start_status(period_s=3600)
    return sim, [apf_shell, lyap_shell, nav_shell, sim_shell]


@pytest.mark.parametrize(
    ("name", "mode"),
    [("paper_obstacle", "map"), ("u_trap", "map"), ("crossing_mover", "scan"), ("crossing_mover", "layered")],
)
def test_the_real_shells_over_the_fake_transport_run_the_in_process_episode_exactly(name, mode):
    scenario = load_scenario(name)
    bus = LoopbackBus()
    settings = GraphSettings(obstacles=mode)
    sim, shells = graph_over_loopback(bus, scenario, settings)
    try:
        summary = sim.run_episode()
    finally:
        for shell in shells:
            shell.close()
    assert motion_of(summary) == motion_of(run_in_process(scenario, settings))
    # Every message crossed the bus: one odometry, desired pose and command per step (and the summary).
    keys = [key for key, _ in bus.log]
    assert keys.count(KEYS.cmd_vel) >= summary.steps and keys.count(KEYS.run_summary) == 1
    assert keys.count(KEYS.desired_pose) >= summary.steps
    # Each service timed its answers (arrival → put); the sim's answer is the next odometry.
    for shell in shells:
        times = shell.board.snapshot().handler_us
        assert times is not None and 0.0 < times.p50 <= times.p99 <= times.max, shell.name


@pytest.mark.parametrize(
    ("name", "mode"), [("paper_obstacle", "map"), ("crossing_mover", "scan"), ("room_door", "layered")]
)
def test_the_composed_graph_runs_the_in_process_episode_and_puts_every_message_on_the_bus(name, mode):
    from apfnav.services.composed import ComposedGraph

    scenario, settings, bus = load_scenario(name), GraphSettings(obstacles=mode), LoopbackBus()
    shell = shell_on(bus, "composed")
    alive = set()
    bus.endpoint().watch_tokens(KEYS.all_alive, lambda key, up: up and alive.add(key.rsplit("/", 1)[1]))
    summary = ComposedGraph(shell, scenario, settings).run()
    served = bus.endpoint().query(KEYS.obstacles, 1.0)  # late joiners get the map
    shell.close()
    assert alive == {"sim", "apf", "lyapunov", "navigator"}  # watchers and health checks find the members
    assert motion_of(summary) == motion_of(run_in_process(scenario, settings))
    keys = [key for key, _ in bus.log]
    steps = summary.steps
    assert keys.count(KEYS.odom) == steps + 2 and keys.count(KEYS.desired_pose) == keys.count(KEYS.cmd_vel) == steps + 1
    assert keys.count(KEYS.scan) == steps // 10 + 1 and keys.count(KEYS.run_summary) == 1
    assert keys.count(KEYS.obstacles) == 1 and len(served) == 1
    assert keys.count(KEYS.goal) == 2  # the navigator's target as it changed: the goal, then its success
    # The navigator's feedback at 5 Hz of sim time, and its one result.
    assert keys.count("robot/navigate/result") == 1
    assert keys.count("robot/navigate/feedback") >= int(summary.sim_time_s / 0.2) - 1
    scan_then_odom = [k for k in keys if k in (KEYS.scan, KEYS.odom)][:2]
    assert scan_then_odom == [KEYS.scan, KEYS.odom]  # a step's scan before its odometry, as the sim puts them


def test_handler_times_count_only_the_first_put_on_the_arrival_thread():
    import threading

    from apfnav.common.service import HandlerTimes

    times = HandlerTimes()
    times.answered()  # no arrival on this thread: not an answer
    assert times.percentiles() is None
    times.arrived()
    time.sleep(0.002)
    other = threading.Thread(target=times.answered)  # another thread's put is not this arrival's answer
    other.start()
    other.join()
    assert times.percentiles() is None
    times.answered()
    times.answered()  # a second put for the same arrival is not timed again
    first = times.percentiles()
    assert first is not None and first.p50 >= 2000.0 and first.max == first.p50
    times.record(0.000_010)
    assert times.percentiles().p50 < first.p50


def test_a_shell_counts_and_drops_bad_input_and_survives_a_failing_handler():
    bus = LoopbackBus()
    shell = shell_on(bus, "probe")
    seen = []

    def handler(odom):
        if odom.x > 1.0:
            raise RuntimeError("boom")
        seen.append(odom)

    shell.subscribe(KEYS.odom, Codec(Odometry), handler)
    pub = bus.endpoint().publisher(KEYS.odom)
    pub.put(b"\x00garbage")
    pub.put(encode(Twist(stamp=0.0, v=0.0, omega=0.0)))  # the wrong type
    pub.put(encode(Odometry(stamp=0.0, x=2.0, y=0.0, theta=0.0)))  # the handler raises
    pub.put(encode(Odometry(stamp=0.1, x=0.5, y=0.0, theta=0.0)))
    status = shell.board.snapshot()
    assert (status.received, status.rejected) == (4, 2)
    assert "RuntimeError: boom" in status.last_error
    assert [o.stamp for o in seen] == [0.1]


def test_status_and_liveliness_go_out_on_the_bus_and_close_withdraws_the_token():
    bus = LoopbackBus()
    watcher, events = shell_on(bus, "watcher"), []
    watcher.watch_alive(lambda service, alive: events.append((service, alive)))
    statuses = []
    watcher.subscribe(KEYS.all_status, Codec(Status), statuses.append)
    shell = shell_on(bus, "apf")
    shell.start_status(period_s=3600)
    shell.set_state("running", "ok")
    shell.close()
    assert events == [("apf", True), ("apf", False)]
    assert [s.state for s in statuses if s.service == "apf"] == ["starting", "running", "stopped"]


def test_the_planner_shell_waits_for_map_and_goal_then_answers_each_odometry():
    bus = LoopbackBus()
    shell = shell_on(bus, "apf")
    ApfService(shell, Planning(GraphSettings().planner.planner(0.22, 0.05), "layered"))
    answers = []
    bus.endpoint().subscribe(KEYS.desired_pose, lambda _k, payload: answers.append(Codec(DesiredPose).decode(payload)))
    pub = bus.endpoint().publisher(KEYS.odom)
    pub.put(encode(Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0)))
    assert answers == [] and shell.board.state == "waiting"
    scenario = load_scenario("paper_obstacle")
    bus.endpoint().publisher(KEYS.obstacles).put(encode(scenario.obstacle_map()))
    bus.endpoint().publisher(KEYS.goal).put(encode(scenario.goal_message()))
    assert [a.stamp for a in answers] == [0.0]  # the odometry that waited for map and goal, answered
    pub.put(encode(Odometry(stamp=0.02, x=1.0, y=1.0, theta=0.0)))
    assert [a.stamp for a in answers] == [0.0, 0.02] and shell.board.state == "running"
    pub.put(encode(Odometry(stamp=0.01, x=1.0, y=1.0, theta=0.0)))  # backwards: refused, counted
    assert len(answers) == 2 and shell.board.rejected == 1


# -- the sim's command inbox ---------------------------------------------------
def test_the_inbox_takes_only_commands_answering_published_odometry_in_order():
    inbox = CommandInbox()
    inbox.odom_published(0.0, 1.0)
    inbox.odom_published(0.02, 1.01)
    with pytest.raises(InvalidMessageError, match="answers no recent odometry"):
        inbox.offer(Twist(stamp=0.04, v=0.1, omega=0.0))
    inbox.offer(Twist(stamp=0.02, v=0.1, omega=0.0))
    assert inbox.take_latest().stamp == 0.02
    assert inbox.take_latest() is None  # taken once
    with pytest.raises(InvalidMessageError, match="older than the command in force"):
        inbox.offer(Twist(stamp=0.0, v=0.2, omega=0.0))
    assert len(inbox.latencies) == 1


def test_the_inbox_in_lockstep_waits_for_an_answer_from_a_whole_graph():
    inbox = CommandInbox()
    inbox.odom_published(0.0, 0.0)
    inbox.offer(Twist(stamp=0.0, v=0.0, omega=0.0, state="holding"))  # no planner yet: not an answer
    assert inbox.wait_for(0.0, timeout_s=0.01) is None
    inbox.offer(Twist(stamp=0.0, v=0.1, omega=0.0))
    assert inbox.wait_for(0.0, timeout_s=0.01).v == 0.1


# -- the controller's matching -------------------------------------------------
ODOM = Odometry(stamp=0.02, x=1.0, y=1.0, theta=0.0)
DESIRED = DesiredPose(stamp=0.02, x=1.01, y=1.0, theta=0.0)


def matcher():
    m = CommandMatcher(Controller())
    m.set_goal(Goal(x=4.0, y=1.0))
    return m


@pytest.mark.parametrize("desired_first", [True, False])
def test_matching_gives_the_same_command_whichever_message_arrives_first(desired_first):
    m = matcher()
    m.planner_alive = True
    if desired_first:
        assert m.on_desired(DESIRED) is None
        command = m.on_odom(ODOM)
    else:
        assert m.on_odom(ODOM) is None
        command = m.on_desired(DESIRED)
    reference = matcher().controller.command(ODOM, DESIRED)
    assert command == reference and command.v > 0


def test_a_resent_odometry_gets_the_same_command_object_and_no_planner_means_hold():
    m = matcher()
    assert m.on_odom(ODOM).state == "holding"  # planner not alive, no desired pose
    first = m.on_desired(DESIRED)
    assert m.on_desired(DESIRED) is first
    assert m.on_odom(Odometry(stamp=0.04, x=1.0, y=1.0, theta=0.0)) is None  # planner alive now: wait for it


def test_an_answer_late_by_more_than_the_stop_distance_s_time_drives_no_farther_than_it_in_that_time():
    """(M2) a lagging graph: desired poses for odometry k arrive once the controller has seen odometry
    0.24 s and 0.5 s newer (the limit is 0.05 m / 0.26 m/s = 0.19 s) and 0.16 s newer."""
    m = CommandMatcher(Controller(monitor=CollisionMonitor(stop_distance_m=0.05)))
    m.set_goal(Goal(x=4.0, y=1.0))
    m.planner_alive = True
    assert m.controller.input_age_limit_s == pytest.approx(0.05 / 0.26)
    for k in range(26):
        assert m.on_odom(Odometry(stamp=k * 0.02, x=1.0, y=1.0, theta=0.0)) is None
    far = DesiredPose(stamp=0.0, x=2.0, y=1.0, theta=0.0)  # 1 m ahead: v saturates at v_max
    late = m.on_desired(far)  # 0.5 s behind: 0.05 / 0.5 = 0.1 m/s
    assert late.state == "tracking" and late.v == pytest.approx(0.10) and "0.50 s behind" in late.detail
    later = m.on_desired(msgspec.structs.replace(far, stamp=0.26))  # 0.24 s: 0.208 → 0.20 m/s
    assert later.v == pytest.approx(0.20) and m.late == 2
    in_time = m.on_desired(msgspec.structs.replace(far, stamp=0.34))  # 0.16 s: within the limit
    assert in_time.v == pytest.approx(0.26) and in_time.detail == "" and m.late == 2
    no_monitor = matcher()  # no stop distance: no limit
    no_monitor.planner_alive = True
    no_monitor.on_odom(ODOM)
    no_monitor.on_odom(Odometry(stamp=5.0, x=1.0, y=1.0, theta=0.0))
    assert no_monitor.on_desired(DESIRED) == matcher().controller.command(ODOM, DESIRED)


def test_a_stamp_back_to_zero_starts_a_new_episode_and_forgets_a_reached_goal():
    m = CommandMatcher(Controller())
    m.set_goal(Goal(x=1.0, y=1.0))
    m.planner_alive = True
    at_goal = Odometry(stamp=5.0, x=1.0, y=1.0, theta=0.0)
    m.on_odom(at_goal)
    assert m.on_desired(DesiredPose(stamp=5.0, x=1.0, y=1.0, theta=0.0)).state == "goal_reached"
    restart = Odometry(stamp=0.0, x=0.0, y=0.0, theta=0.0)
    m.on_odom(restart)
    assert m.on_desired(DesiredPose(stamp=0.0, x=0.01, y=0.0, theta=0.0)).state == "tracking"


# -- the access-control builder ------------------------------------------------
def test_access_control_lets_each_identity_put_only_on_its_own_keys():
    acl = router_access_control("fleet/r1")
    rules = {rule["id"]: rule for rule in acl["rules"]}
    policies = {subject: policy["rules"] for policy in acl["policies"] for subject in policy["subjects"]}
    assert acl["default_permission"] == "deny"

    def may_put(identity, key):
        granted = policies.get(identity, []) + policies["authenticated"]
        return any(
            "put" in rules[r].get("messages", [])
            and "ingress" in rules[r]["flows"]
            and any(key_matches(expr, key) for expr in rules[r]["key_exprs"])
            for r in granted
        )

    assert may_put("lyapunov", "fleet/r1/cmd_vel") and not may_put("apf", "fleet/r1/cmd_vel")
    assert may_put("sim", "fleet/r1/odom") and not may_put("operator", "fleet/r1/odom")
    assert may_put("navigator", "fleet/r1/goal") and not may_put("operator", "fleet/r1/goal")
    assert may_put("navigator", "fleet/r1/navigate/result") and not may_put("lyapunov", "fleet/r1/goal")
    assert may_put("apf", "fleet/r1/status/apf")
    assert not may_put("sim", "robot/odom")  # another namespace: nobody
    subjects = {s["id"]: s.get("cert_common_names") for s in acl["subjects"]}
    assert subjects["lyapunov"] == ["lyapunov"] and subjects["authenticated"] is None


def test_key_expressions_match_like_zenoh():
    assert key_matches("robot/status/*", "robot/status/apf")
    assert not key_matches("robot/status/*", "robot/status/apf/x")
    assert key_matches("robot/**", "robot/status/apf") and key_matches("robot/**", "robot")
    assert not key_matches("robot/odom", "robot/odometry")


def test_loopback_query_asks_every_queryable_on_the_key():
    bus = LoopbackBus()
    bus.endpoint().serve(KEYS.obstacles, lambda: b"map")
    bus.endpoint().serve(KEYS.goal, lambda: b"goal")
    assert bus.endpoint().query(KEYS.obstacles, 1.0) == [b"map"]


def test_summary_round_trips_through_its_json_into_the_struct():
    from apfnav.common.messages import summary_from_json, summary_to_json

    summary = run_in_process(load_scenario("paper_no_obstacle"))
    assert summary_from_json(summary_to_json(summary)) == summary
    with pytest.raises(msgspec.ValidationError):
        summary_from_json('{"scenario": "x"}')
    assert math.isfinite(summary.final_x)


def test_from_the_scan_the_planner_and_controller_never_read_the_map_and_the_monitor_always_reads_the_scan():
    scenario = load_scenario("crossing_mover")
    bus = LoopbackBus()
    sim, shells = graph_over_loopback(bus, scenario, GraphSettings(obstacles="scan"))
    try:
        summary = sim.run_episode()
    finally:
        for shell in shells:
            shell.close()
    apf, lyapunov = (shell.transport for shell in shells[:2])
    for transport in (apf, lyapunov):
        assert KEYS.obstacles not in transport.subscribed and KEYS.obstacles not in transport.queried
        assert KEYS.scan in transport.subscribed
    assert summary.outcome == "reached"
    # The control: from the map (alone or layered) the same shells do subscribe to and query the map.
    for source in ("map", "layered"):
        _, map_shells = graph_over_loopback(LoopbackBus(), scenario, GraphSettings(obstacles=source))
        try:
            for transport in (shell.transport for shell in map_shells[:2]):
                assert KEYS.obstacles in transport.subscribed
                deadline = time.monotonic() + 10.0
                while KEYS.obstacles not in transport.queried and time.monotonic() < deadline:
                    time.sleep(0.01)  # the map query runs on its own thread
                assert KEYS.obstacles in transport.queried
            # The planner reads the scan only when layered; the collision monitor always does (safety layer).
            assert (KEYS.scan in map_shells[0].transport.subscribed) == (source == "layered")
            assert KEYS.scan in map_shells[1].transport.subscribed
        finally:
            for shell in map_shells:
                shell.close()


def test_bad_scans_are_counted_and_dropped_and_the_planner_keeps_answering():
    bus = LoopbackBus()
    shell = shell_on(bus, "apf")
    scenario = load_scenario("corridor_walls")
    ApfService(shell, Planning(GraphSettings().planner.planner(0.22, 0.05), "scan"))
    bus.endpoint().publisher(KEYS.goal).put(encode(scenario.goal_message()))
    answers = []
    bus.endpoint().subscribe(KEYS.desired_pose, lambda _k, payload: answers.append(Codec(DesiredPose).decode(payload)))
    scan_pub, odom_pub = bus.endpoint().publisher(KEYS.scan), bus.endpoint().publisher(KEYS.odom)
    good = msgspec.msgpack.decode(encode(LidarModel(scenario).scan(1.0, 3.0, 1.5, 0.0)))
    bad = [
        good | {"ranges_m": good["ranges_m"][:-1]},  # the wrong beam count for its angles
        good | {"ranges_m": [math.nan] + good["ranges_m"][1:]},
        good | {"ranges_m": [-0.3] + good["ranges_m"][1:]},
        good | {"stamp": 0.5},  # backward, after the good one at 1.0
    ]
    scan_pub.put(msgspec.msgpack.encode(good))
    for payload in bad:
        scan_pub.put(msgspec.msgpack.encode(payload))
    assert shell.board.rejected == len(bad)
    for k, stamp in enumerate((1.0, 1.02)):
        odom_pub.put(encode(Odometry(stamp=stamp, x=3.0, y=1.5, theta=0.0)))
        assert len(answers) == k + 1
    assert shell.board.state == "running"


def test_one_sim_service_serves_a_fleet_under_each_robot_s_keys_and_declares_each_robot_s_token():
    from apfnav.common.scenario import load_world

    bus = LoopbackBus()
    tokens = set()
    bus.endpoint().watch_tokens("fleet/**", lambda key, up: up and tokens.add(key))
    shell = ServiceShell("sim", bus.endpoint(), Keys("fleet"))
    SimService(shell, load_world("fleet_swap2"), GraphSettings().sim, EpisodeSettings(lockstep=True, settle_s=0.0))
    shell.start_status(period_s=3600)
    served = {key: bus.endpoint().query(key, 1.0) for key in ("fleet/r1/obstacles", "fleet/r2/obstacles")}
    shell.close()
    assert {"fleet/alive/sim", "fleet/r1/alive/sim", "fleet/r2/alive/sim"} <= tokens  # health --ns fleet/r1 sim
    assert all(len(replies) == 1 for replies in served.values())
    assert "fleet/*/cmd_vel" in shell.transport.subscribed  # one wildcard for every robot's commands


def test_a_command_is_proof_of_its_controller_s_life_before_the_token_arrives():
    """The controller's token can reach the sim after its first commands (another path through the
    network): the sim applies them, as the planner's shell counts a desired pose as proof of life."""
    bus = LoopbackBus()
    answers, targets = bus.endpoint().publisher(KEYS.cmd_vel), bus.endpoint().publisher(KEYS.goal)

    def answer(_key, payload):  # a controller that never declared its token (and a navigator)
        odom = Codec(Odometry).decode(payload)
        answers.put(encode(Twist(stamp=odom.stamp, v=0.2, omega=0.0, state="tracking")))
        targets.put(encode(Goal(x=4.0, y=4.5, decided_s=odom.stamp, lockstep=True)))

    bus.endpoint().subscribe(KEYS.odom, answer)
    shell = shell_on(bus, "sim")
    episode = EpisodeSettings(lockstep=True, settle_s=0.0, time_limit_s=1.0)
    sim = SimService(shell, load_scenario("paper_no_obstacle"), GraphSettings().sim, episode)
    shell.start_status(period_s=3600)
    summary = sim.run_episode()
    shell.close()
    assert summary.outcome == "timeout" and summary.path_length_m > 0.1  # it drove on those commands


def test_a_planner_that_joins_after_the_sim_primes_in_lockstep_still_gets_the_whole_episode():
    """The sim re-sends odometry 0 while the controller, with no planner yet, answers ``holding``: the
    navigator must not decide step 0 from that, or the planner joining late finds only a target
    decided at 0, none for odometry 0, and the graph waits for ever."""
    scenario = load_scenario("paper_obstacle")
    settings = GraphSettings(obstacles="map")
    bus = LoopbackBus()
    lyap_shell, nav_shell, sim_shell = shell_on(bus, "lyapunov"), shell_on(bus, "navigator"), shell_on(bus, "sim")
    r, tol = scenario.robot_radius, scenario.goal_tolerance_m
    LyapunovService(lyap_shell, settings.controller.controller(r, Zones.of(scenario)), "apf", "map")
    NavigatorService(nav_shell, scenario, "", radius_m=r, lockstep=True)
    sim = SimService(sim_shell, scenario, settings.sim, EpisodeSettings(lockstep=True, settle_s=0.0))
    summaries = []
    stepping = threading.Thread(target=lambda: summaries.append(sim.run_episode()), daemon=True)
    stepping.start()

    def sent(key, state=b""):
        return [m for k, m in bus.log if k == key and state in m]

    deadline = time.monotonic() + 30.0
    while len(sent(KEYS.odom)) < 3 and time.monotonic() < deadline:  # odometry 0, re-sent twice
        time.sleep(0.01)
    assert len(sent(KEYS.odom)) >= 3 and sent(KEYS.cmd_vel, b"holding") and not sent(KEYS.desired_pose)
    apf_shell = shell_on(bus, "apf")
    ApfService(apf_shell, Planning(settings.planner.planner(r, tol), "map", scenario.workspace))
    stepping.join(timeout=120.0)
    sim_shell.stop_event.set()  # a hung graph ends the thread, and the assertion below says so
    stepping.join(timeout=10.0)
    for shell in (apf_shell, lyap_shell, nav_shell, sim_shell):
        shell.close()
    assert summaries and motion_of(summaries[0]) == motion_of(run_in_process(scenario, settings))


def test_a_stop_signal_handed_to_another_thread_still_stops_the_waiting_main_thread():
    """The kernel may give a process's SIGTERM to any thread that does not block it (zenoh's runtime
    threads do not); an untimed wait in the main thread then never ran the handler, and podman's stop
    killed the planner after its 10 s grace (CI)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import signal, sys, threading
        from apfnav.common.signals import StopSignals, wait_until_stopped
        stops = StopSignals().install()
        threading.Timer(0.3, lambda: signal.pthread_kill(threading.get_ident(), signal.SIGTERM)).start()
        wait_until_stopped(stops.event)
        sys.exit(stops.exit_status())
        """
    )
    assert subprocess.run([sys.executable, "-c", code], timeout=30).returncode == 143
