"""Fleets over a real Zenoh network: one sim, planner and controller processes serving many robots,
lockstep equal to the in-process fleet loop, and a planner shard killed mid-run."""

import json

import pytest

from apfnav.common.keys import Keys
from apfnav.common.messages import summary_from_json
from apfnav.common.processes import apfnav_argv
from apfnav.common.scenario import load_world
from apfnav.common.transport import ZenohTransport
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from apfnav.services.graph import run_in_process
from apfnav.tools.launch import start_graph
from tests.envelope import motion_of
from tests.integration.conftest import GraphWatcher, run_launcher

pytestmark = pytest.mark.integration


def test_a_lockstep_fleet_over_zenoh_is_the_in_process_fleet_loop_step_for_step(env, router, processes, tmp_path):
    path = tmp_path / "summary.json"
    sim_args = ["--lockstep", "--summary", str(path)]
    graph = start_graph(processes, "fleet_swap2", ["--connect", router], sim_args=sim_args)
    assert graph["sim"].popen.wait(timeout=120) == 0
    over_zenoh = summary_from_json(path.read_bytes())
    in_process = run_in_process(load_world("fleet_swap2"))
    assert over_zenoh.outcome == in_process.outcome == "reached"
    assert over_zenoh.steps == in_process.steps and over_zenoh.robot_collisions == 0
    for name, robot in in_process.robots.items():
        other = over_zenoh.robots[name]
        assert (other.final_x, other.final_y) == (robot.final_x, robot.final_y)
        assert other.time_to_goal_s == robot.time_to_goal_s
        assert other.path_length_m == robot.path_length_m and other.min_clearance_m == robot.min_clearance_m


@pytest.mark.slow
def test_apfnav_run_drives_a_fleet_and_prints_the_fleet_summary(env):
    rc, summary, stderr = run_launcher(env, "fleet_cross4", "--lockstep")
    assert rc == 0, stderr[-2000:]
    assert summary.scenario == "fleet_cross4" and summary.outcome == "reached" and summary.robot_collisions == 0
    assert set(summary.robots) == {"r1", "r2", "r3", "r4"}
    assert summary.time_to_goal_s == max(r.time_to_goal_s for r in summary.robots.values())


def test_a_composed_fleet_run_is_the_in_process_fleet_loop(env):
    rc, summary, stderr = run_launcher(env, "fleet_swap2", "--lockstep", "--composed")
    assert rc == 0, stderr[-2000:]
    assert motion_of(summary) == motion_of(run_in_process(load_world("fleet_swap2")))
    assert set(summary.robots) == {"r1", "r2"}


def _stopped_at(watcher: GraphWatcher, after_stamp: float) -> float | None:
    """The first stamp after ``after_stamp`` at rest (called by wait_until, under the watcher's lock)."""
    return next((stamp for stamp, v in watcher.samples if stamp > after_stamp and v == 0.0), None)


@pytest.mark.slow
def test_killing_one_of_two_planner_shards_stops_only_its_robots_and_a_restart_brings_all_home(
    env, router, processes, tmp_path, capsys
):
    """fleet_cross4 in real time x2 with the planner split in two (--shard 1/2: r1, r3; 2/2: r2, r4)."""
    connection = ["--connect", router]
    shard = {k: apfnav_argv("apf", "fleet_cross4", "--shard", f"{k}/2", *connection) for k in (1, 2)}
    processes.start("apf1", shard[1])
    processes.start("apf2", shard[2])
    processes.start("lyapunov", apfnav_argv("lyapunov", "fleet_cross4", *connection))
    processes.start("navigator", apfnav_argv("navigator", "fleet_cross4", *connection))
    path = tmp_path / "summary.json"
    argv = apfnav_argv("sim", "fleet_cross4", "--speed", "2", "--summary", str(path), *connection)
    sim = processes.start("sim", argv)
    transport = ZenohTransport(open_session(ConnectionOptions(mode="peer", connect=(router,))))
    try:
        robots = {name: GraphWatcher(transport, Keys(f"fleet/{name}")) for name in ("r1", "r2", "r3", "r4")}
        robots["r2"].wait_for_sim_time(4.0, timeout_s=60)
        processes.get("apf2").kill()
        killed_at = max(w.latest()[0] for w in robots.values())
        stops = {}
        for name in ("r2", "r4"):
            stops[name] = robots[name].wait_until(lambda w: _stopped_at(w, killed_at), 10.0, f"{name} stopped")
        for name, stopped in stops.items():
            assert stopped - killed_at <= 0.5, f"{name} stopped {stopped - killed_at:.2f} s of sim time after the kill"
        robots["r1"].wait_for_sim_time(killed_at + 2.0, timeout_s=30)
        for name in ("r1", "r3"):  # the other shard's robots drove on
            moving = [v for stamp, v in robots[name].after(killed_at) if stamp <= killed_at + 2.0]
            assert moving and min(moving) > 0.05, f"{name} slowed to {min(moving):.3f} m/s"
        for name in ("r2", "r4"):  # and the dead shard's robots stayed stopped
            held = [v for stamp, v in robots[name].after(stops[name]) if stamp <= killed_at + 2.0]
            assert held and max(held) == 0.0
        processes.start("apf2", shard[2])
        assert sim.popen.wait(timeout=120) == 0
    finally:
        transport.close()
    summary = json.loads(path.read_text())
    assert summary["outcome"] == "reached" and summary["robot_collisions"] == 0
    outcomes = {name: r["outcome"] for name, r in summary["robots"].items()}
    assert outcomes == dict.fromkeys(("r1", "r2", "r3", "r4"), "reached")
    with capsys.disabled():
        stop = ", ".join(f"{n} {s - killed_at:.2f} s" for n, s in stops.items())
        arrived = summary["time_to_goal_s"]
        print(f"\n[fleet shards] killed at {killed_at:.2f} s sim; stopped after: {stop}; all in at {arrived} s")



@pytest.mark.slow
def test_a_recorded_fleet_shows_every_robot_with_its_path_under_its_own_name(env, tmp_path):
    from apfnav.tools.report import read_recording

    rc, summary, stderr = run_launcher(env, "fleet_swap2", "--lockstep", "--record", str(tmp_path / "fleet.rrd"))
    assert rc == 0, stderr[-2000:]
    rec = read_recording(tmp_path / "fleet.rrd")
    for name, robot in summary.robots.items():
        for entity in ("robot", "path", "goal", "desired_pose", "scan", "forces/net"):
            assert f"world/robots/{name}/{entity}" in rec.rows, f"world/robots/{name}/{entity}"
        assert rec.rows[f"plots/{name}/v"] == summary.steps + 1  # every step's command, and the last
        t, xy = rec.positions[f"world/robots/{name}/robot"]
        assert xy[-1] == pytest.approx([robot.final_x, robot.final_y], abs=1e-6)
        path = rec.strips[f"world/robots/{name}/path"][0]  # logged every few steps: ends near the last pose
        start = load_world("fleet_swap2").member(name).start
        assert path[0] == pytest.approx([start.x, start.y], abs=1e-6) and len(path) > 100
        assert abs(path[-1][0] - xy[-1][0]) < 0.02 and abs(path[-1][1] - xy[-1][1]) < 0.02
    assert "world/bounds" in rec.rows and "world/robot" not in rec.rows  # one world; no robot outside it
    assert any("reached" in text for text in rec.texts)
