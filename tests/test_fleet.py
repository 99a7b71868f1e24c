"""Fleets without a network: the scenario format, the shared world, what each planner sees of the others,
mutual avoidance and the fleet summary (docs/contract/scenarios.md, "Fleets")."""

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from apfnav.common.field import neighbour_forces
from apfnav.common.fleet import FleetKeys, FleetTable, choose_robots, parse_shard, shard_robots
from apfnav.common.messages import Odometry, Twist
from apfnav.common.scenario import Fleet, ScenarioError, load_world, parse_world
from apfnav.services.graph import run_in_process
from apfnav.services.sim.world import WorldSim

HERE = Path(__file__).parent

SWAP = """
name = "swap"
time_limit_s = 60.0
[workspace]
x_min = 0.0
x_max = 6.0
y_min = 0.0
y_max = 3.0
[[robots]]
name = "a"
start = { x = 1.0, y = 1.5, theta = 0.0 }
goal = { x = 5.0, y = 1.5 }
[[robots]]
name = "b"
start = { x = 5.0, y = 1.5, theta = 3.1416 }
goal = { x = 1.0, y = 1.5 }
"""


def swap(text: str = SWAP) -> Fleet:
    fleet = parse_world(text, "swap.toml", "toml")
    assert isinstance(fleet, Fleet)
    return fleet


def test_a_fleet_file_gives_each_robot_a_single_robot_scenario_in_the_same_world():
    fleet = load_world("fleet_circle8")
    assert isinstance(fleet, Fleet) and fleet.names == [f"r{i}" for i in range(1, 9)]
    r3 = fleet.member("r3")
    assert (r3.start.x, r3.start.y, r3.goal.x, r3.goal.y) == (3.5, 6.0, 3.5, 1.0)
    assert r3.workspace == fleet.workspace and r3.robot_radius == 0.22 and r3.time_limit_s == 180.0
    with pytest.raises(KeyError, match="no robot 'r9'"):
        fleet.member("r9")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('name = "b"', 'name = "a"'), r"robot name 'a' is used twice - at `\$.robots\[1\].name`"),
        (('name = "b"', 'name = "B"'), r"robots\[1\].name"),
        (("x = 5.0, y = 1.5, theta = 3.1416", "x = 1.3, y = 1.5, theta = 3.1416"), "overlap at their starts"),
        (("goal = { x = 1.0, y = 1.5 }", "goal = { x = 5.2, y = 1.6 }"), "'a' and 'b' overlap at their goals"),
        (("goal = { x = 5.0, y = 1.5 }", "goal = { x = 5.9, y = 1.5 }"), r"does not fit .*robots\[0\]"),
        (('name = "swap"', 'name = "swap"\nstart = { x = 1.0, y = 1.0 }'), "not `start`/`goal`"),
        (("goal = { x = 1.0, y = 1.5 }", ""), r"needs \[goal\] or \[\[waypoints\]\] - at `\$.robots\[1\].goal`"),
        (("goal = { x = 1.0, y = 1.5 }", "[robots.mission]\nloops = 2"), r"needs \[\[waypoints\]\].*robots\[1\]"),
        (("goal = { x = 1.0, y = 1.5 }", "[[robots.waypoints]]\nx = 5.2\ny = 1.6"), "overlap at their goals"),
    ],
)
def test_a_bad_fleet_is_refused_naming_the_robot_and_the_field(change, message):
    with pytest.raises(ScenarioError, match=message):
        swap(SWAP.replace(*change, 1) if change[0] != 'name = "b"' else SWAP.replace(*change))


def test_shards_split_a_fleet_by_the_scenarios_order_and_robots_must_exist():
    names = [f"r{i}" for i in range(1, 8)]
    assert shard_robots(names, 1, 2) == ["r1", "r3", "r5", "r7"] and shard_robots(names, 2, 2) == ["r2", "r4", "r6"]
    assert sorted(shard_robots(names, 1, 3) + shard_robots(names, 2, 3) + shard_robots(names, 3, 3)) == sorted(names)
    assert parse_shard("2/3") == (2, 3)
    for bad in ("0/2", "3/2", "x", "1/2/3"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)
    assert choose_robots(names, ["r2"], None) == ["r2"] and choose_robots(names, None, None) == names
    with pytest.raises(ValueError, match="no robot r9"):
        choose_robots(names, ["r1", "r9"], None)
    keys = FleetKeys("fleet")
    assert keys.robot("r2").odom == "fleet/r2/odom" and keys.every("alive/apf") == "fleet/*/alive/apf"
    assert keys.robot_of("fleet/r2/cmd_vel") == "r2" and keys.robot_of("robot/odom") is None


def test_a_planner_sees_the_others_from_their_odometry_strictly_older_than_its_own_carried_forward():
    table = FleetTable(radius_m=0.22)
    table.update("a", Odometry(0.0, 1.0, 1.0, 0.0))
    table.update("b", Odometry(0.0, 3.0, 1.0, math.pi, v=0.2))
    assert table.neighbours_of("a", 0.0).shape == (0, 5)  # nothing is older than step 0
    table.update("b", Odometry(0.02, 2.996, 1.0, math.pi, v=0.2))  # b's step 1 came before a's
    rows = table.neighbours_of("a", 0.02)
    # b's step 0, carried 0.02 s forward at its velocity: whatever arrived first within step 1.
    assert rows == pytest.approx(np.array([[3.0 - 0.2 * 0.02, 1.0, -0.2, 0.2 * math.sin(math.pi), 0.22]]))
    table.update("a", Odometry(0.02, 1.0, 1.0, 0.0))
    assert table.neighbours_of("b", 0.02)[0, :2] == pytest.approx([1.0, 1.0])
    assert table.neighbours_of("a", 0.04)[0, 0] == pytest.approx(2.996 - 0.2 * 0.02)  # now step 1 is older


def _uncached(updates, name, stamp, depth=16):
    """What a table that never kept a view says: one fed the same odometry, asked once."""
    fresh = FleetTable(radius_m=0.22, depth=depth)
    for robot, odom in updates:
        fresh.update(robot, odom)
    return fresh.neighbours_of(name, stamp)


@pytest.mark.parametrize("depth", [16, 3])  # 3: histories fill, and views use their oldest rows
def test_the_view_kept_per_sim_time_answers_as_a_fresh_table_whatever_came_between(depth):
    """Lockstep steps, real-time interleavings, re-sends with new values, a late odometry, a restart:
    after every update each robot's neighbours equal those of a table fed the same and asked once."""
    rng = np.random.default_rng(3)
    names = [f"r{i}" for i in range(30)]  # above TREE_FROM: the view has its KD-tree
    table, updates, stamps = FleetTable(radius_m=0.22, depth=depth), [], dict.fromkeys(names, -1)
    last_asked = 0.0
    for event in range(400):
        name = names[int(rng.integers(len(names)))]
        k = stamps[name] + int(rng.choice([1, 1, 1, 0, 2, -1])) if event != 250 else 0  # 250: a restart
        k = max(k, 0)
        stamps[name] = k
        odom = Odometry(k * 0.02, *rng.uniform(0.0, 6.0, 2), float(rng.uniform(-3, 3)), v=float(rng.uniform(0, 0.3)))
        table.update(name, odom)
        updates.append((name, odom))
        asker = names[int(rng.integers(len(names)))]
        newest = max(stamps.values()) * 0.02  # asked again and again while the laggards' odometry comes
        asked = [newest, odom.stamp, max(newest - 0.1, 0.0)]  # the last: a planner that lags
        asked = asked[event % 3 :] + asked[: event % 3]
        for stamp in (last_asked, *asked):  # the first: the kept view, after one more update
            got = table.neighbours_of(asker, stamp)
            assert np.array_equal(got, _uncached(updates, asker, stamp, depth), equal_nan=True)
        last_asked = asked[-1]


def test_a_lagging_planner_sees_a_robot_whose_odometry_has_passed_the_time_it_asks_for():
    """Real time: b's odometry runs ahead of a's. a still sees b, from b's odometry strictly older than
    a's time while it is kept, and carried back from the oldest kept one once all are newer."""
    table = FleetTable(radius_m=0.22)
    updates = []
    for k in range(table.depth + 10):  # b drives +x at 0.2 m/s, x = 3 + 0.004 k
        updates.append(("b", Odometry(k * 0.02, 3.0 + 0.004 * k, 1.0, 0.0, v=0.2)))
        table.update(*updates[-1])
    newest = table.depth + 9
    for k_asked in (newest - 2, newest - table.depth + 2):  # b's k − 1 is still kept: the lockstep row
        rows = table.neighbours_of("a", k_asked * 0.02)
        assert rows[:, 0] == pytest.approx([3.0 + 0.004 * (k_asked - 1) + 0.2 * 0.02])
    oldest = newest - table.depth + 1
    rows = table.neighbours_of("a", (oldest - 3) * 0.02)  # older than all kept: carried back 3 steps
    assert rows[:, 0] == pytest.approx([3.0 + 0.004 * oldest - 0.2 * 3 * 0.02])
    assert np.array_equal(rows, _uncached(updates, "a", (oldest - 3) * 0.02))
    assert len(table.neighbours_of("a", oldest * 0.02 - table.max_age_s - 0.1)) == 0  # too far back


def test_a_reach_query_keeps_every_robot_within_reach_in_the_table_s_order_with_the_same_bits():
    rng = np.random.default_rng(5)
    table = FleetTable(radius_m=0.22)
    for i in range(200):
        for k in (0, 1):
            x, y = rng.uniform(0.0, 20.0, 2)
            table.update(f"r{i:03d}", Odometry(k * 0.02, x, y, float(rng.uniform(-3, 3)), v=0.2))
    every = table.neighbours_of("r007", 0.04)
    for x, y, reach in [(3.0, 4.0, 1.22), (10.0, 10.0, 4.15), (19.0, 1.0, 0.3), (-50.0, 0.0, 2.0)]:
        some = table.neighbours_of("r007", 0.04, x, y, reach)
        within = np.hypot(every[:, 0] - x, every[:, 1] - y) <= reach + every[:, 4]
        chosen = np.isin(every[:, :2], some[:, :2]).all(axis=1)
        assert within.sum() <= len(some) < len(every) and chosen[within].all()  # none within reach missed
        assert np.array_equal(some, every[chosen])  # the same rows, bit for bit, in the same order


def test_keep_right_pushes_a_robot_to_its_right_past_one_ahead_and_not_past_one_behind():
    ahead = np.array([[1.0, 0.0, 0.0, 0.0, 0.22]])  # a robot 1 m ahead on the way to go (+x)
    fx, fy, nearest = neighbour_forces(0.0, 0.0, 1.0, 0.0, ahead, 0.22, 0.4, 1.0, 1.0, 1e-3)
    assert nearest == pytest.approx(0.56) and fx < 0.0 and fy == pytest.approx(fx)  # back and right, equally
    behind = np.array([[-1.0, 0.0, 0.0, 0.0, 0.22]])
    fx, fy, _ = neighbour_forces(0.0, 0.0, 1.0, 0.0, behind, 0.22, 0.4, 1.0, 1.0, 1e-3)
    assert fx > 0.0 and fy == 0.0
    far = np.array([[3.0, 0.0, 0.0, 0.0, 0.22]])
    assert neighbour_forces(0.0, 0.0, 1.0, 0.0, far, 0.22, 0.4, 1.0, 1.0, 1e-3)[:2] == (0.0, 0.0)


def test_robots_driven_into_each_other_touch_once_and_stop_and_each_lidar_sees_the_other():
    sim = WorldSim(swap(SWAP.replace("x = 5.0, y = 1.5, theta", "x = 3.0, y = 1.5, theta")))
    a_scan = sim.scans()["a"]  # a looks along +x from 0.064 m behind its centre: b's near side is 2 - 0.22 m off
    assert a_scan.ranges_m[0] == pytest.approx(2.0 - 0.22 + 0.064, abs=0.05)
    while sim.outcome is None:
        sim.step({"a": Twist(sim.stamp, 0.26, 0.0), "b": Twist(sim.stamp, 0.26, 0.0)})
    summary = sim.summary(wall_time_s=1.0, clock="lockstep", speed=0.0)
    assert summary.outcome == "collision" and summary.robot_collisions == 1
    assert {r.outcome for r in summary.robots.values()} == {"collision"}
    assert summary.robots["a"].detail == "body touched another robot"
    a, b = sim.robots["a"].state, sim.robots["b"].state
    assert b.x - a.x >= 0.44 and a.v == b.v == 0.0  # stopped at the last free pose, not inside each other


def test_a_fleet_whose_commands_all_come_too_late_stands_still_and_its_deadlock_says_why():
    sim = WorldSim(swap(SWAP))
    while sim.outcome is None:  # every command answers odometry 0.6 s old: out of force as it arrives
        late = max(0.0, sim.stamp - 0.6)
        sim.step({"a": Twist(late, 0.26, 0.0), "b": Twist(late, 0.26, 0.0)})
    summary = sim.summary(wall_time_s=1.0, clock="realtime", speed=1.0)
    assert summary.outcome == "stalled" and summary.detail.startswith("fleet deadlock")
    assert "came too late to be in force" in summary.detail
    # Each drove only on the commands of its first half second (answering odometry 0, still in force).
    assert all(robot.path_length_m < 0.15 for robot in summary.robots.values())


FLEET_SUITE = [  # the larger fleets run with the slow set (the default set keeps two of the shipped three)
    "fleet_swap2",
    "fleet_cross4",
    pytest.param("fleet_circle8", marks=pytest.mark.slow),
    pytest.param(str(HERE / "scenarios/fleet_random12.toml"), marks=pytest.mark.slow, id="fleet_random12"),
]


@pytest.mark.parametrize("name", FLEET_SUITE)
def test_the_fleet_suite_is_reached_without_a_robot_touching_another(name, capsys):
    fleet = load_world(name)
    summary = run_in_process(fleet)
    assert summary.outcome == "reached", summary.detail
    assert summary.robot_collisions == 0 and summary.collisions == 0
    assert set(summary.robots) == set(fleet.names) and all(r.outcome == "reached" for r in summary.robots.values())
    assert summary.min_clearance_m >= fleet.expected.min_clearance_m
    if fleet.expected.max_time_s is not None:
        assert summary.time_to_goal_s <= fleet.expected.max_time_s
    assert summary.time_to_goal_s == max(r.time_to_goal_s for r in summary.robots.values())
    with capsys.disabled():
        clearance = summary.min_clearance_m
        print(f"\n[fleet] {fleet.name}: all in at {summary.time_to_goal_s} s, min clearance {clearance:.3f} m")


def test_each_robot_of_a_fleet_may_have_a_mission_of_its_own_and_a_waypoint_reached_is_progress():
    """Two robots shuttle between their start and goal: their targets move away from the last ones, and
    the run goes on to its time limit (a fleet deadlock once watched the distance to the final goal)."""
    from apfnav.tools.bench.fleets import fleet_toml, shuttling

    lanes = SWAP.replace("x = 1.0, y = 1.5, theta = 0.0", "x = 1.0, y = 0.6, theta = 0.0")
    lanes = lanes.replace("goal = { x = 5.0, y = 1.5 }", "goal = { x = 5.0, y = 0.6 }")
    lanes = lanes.replace("x = 5.0, y = 1.5, theta = 3.1416", "x = 5.0, y = 2.4, theta = 3.1416")
    fleet = shuttling(swap(lanes.replace("goal = { x = 1.0, y = 1.5 }", "goal = { x = 1.0, y = 2.4 }")), 5)
    fleet = parse_world(fleet_toml(msgspec.structs.replace(fleet, time_limit_s=40.0)), "shuttle.toml", "toml")
    b = fleet.member("b")
    assert [(w.x, w.y) for w in b.waypoints] == [(1.0, 2.4), (5.0, 2.4)] and (b.goal.x, b.goal.y) == (5.0, 2.4)
    assert b.mission.loops == 5
    summary = run_in_process(fleet)
    assert summary.outcome == "timeout" and summary.robot_collisions == 0, summary.detail
    for robot in summary.robots.values():
        assert sum(w.reached_at_s is not None for w in robot.waypoints) >= 2  # out and back at least


def test_two_robots_that_cannot_pass_in_a_corridor_end_as_a_fleet_deadlock():
    corridor = SWAP.replace("y_max = 3.0", "y_max = 0.6").replace("y = 1.5", "y = 0.3")
    summary = run_in_process(swap(corridor))
    assert summary.outcome == "stalled" and summary.detail.startswith("fleet deadlock")
    assert summary.robot_collisions == 0


def test_a_fleet_process_fetches_each_robot_s_target_for_that_robot_and_the_world_s_map_once():
    import threading

    from apfnav.common.codec import GOAL, encode
    from apfnav.common.messages import Goal
    from apfnav.common.service import ServiceShell
    from apfnav.common.transport import LoopbackBus
    from apfnav.services.fleet import FleetDispatch, RobotShell

    bus, keys = LoopbackBus(), FleetKeys("fleet")
    server = bus.endpoint()
    for name, x in (("r1", 5.0), ("r2", 1.0)):
        server.serve(keys.robot(name).goal, lambda x=x: encode(Goal(x=x, y=1.5)))
    asked: list[str] = []
    for name in ("r1", "r2"):
        server.serve(keys.robot(name).obstacles, lambda name=name: asked.append(name) or b"map")
    shell = ServiceShell("apf", bus.endpoint(), keys.robot("r1"))
    dispatch = FleetDispatch(shell, keys, "apf")
    got: dict[str, float] = {}
    done = threading.Event()

    def take(name: str):
        def handler(goal: Goal) -> None:
            got[name] = goal.x
            if len(got) == 2:
                done.set()

        return handler

    class Raw:
        @staticmethod
        def decode(payload: bytes) -> bytes:
            return payload

    maps: list[bytes] = []
    try:
        for name in ("r1", "r2"):  # fetched while the first answer is still in flight, and after it came
            RobotShell(dispatch, name).fetch(keys.robot(name).goal, GOAL, take(name))
        assert done.wait(5.0)
        RobotShell(dispatch, "r1").fetch(keys.robot("r1").obstacles, Raw, maps.append)
        for _ in range(50):
            if maps:
                break
            threading.Event().wait(0.05)
        RobotShell(dispatch, "r2").fetch(keys.robot("r2").obstacles, Raw, maps.append)
    finally:
        shell.close()
    assert got == {"r1": 5.0, "r2": 1.0}
    assert maps == [b"map", b"map"] and asked == ["r1"]
