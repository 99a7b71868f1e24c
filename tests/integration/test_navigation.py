"""Goals the way robot users send them, over real processes and a real router: the navigator accepts,
preempts, cancels and rejects (docs/contract/navigation.md), and the summary follows the goals driven."""

from __future__ import annotations

import subprocess
import threading

import msgspec
import pytest

from apfnav.common.codec import NAVIGATION_RESULT, encode
from apfnav.common.keys import Keys, NavigateKeys
from apfnav.common.messages import NavigationResult, Odometry, summary_from_json
from apfnav.common.processes import apfnav_argv
from apfnav.common.scenario import load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from apfnav.tools.launch import start_graph
from tests.envelope import motion_of
from tests.integration.conftest import GraphWatcher

NAV = NavigateKeys(Keys().namespace)


class Results:
    """Every navigation result put on the bus, as a test's own subscriber sees it."""

    def __init__(self, watcher: GraphWatcher) -> None:
        self.seen: list[NavigationResult] = []
        self._lock = threading.Lock()
        watcher.transport.subscribe(NAV.result, self._on_result)

    def _on_result(self, _key: str, payload: bytes) -> None:
        with self._lock:
            self.seen.append(NAVIGATION_RESULT.decode(payload))

    def of(self, goal_id: str) -> NavigationResult | None:
        with self._lock:
            return next((r for r in self.seen if r.goal_id == goal_id), None)


def apfnav(env, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(apfnav_argv(*args), env=env, capture_output=True, text=True, timeout=timeout_s)


def real_time_graph(processes, router, scenario: str, summary_path, speed: str = "2") -> object:
    sim_args = ("--speed", speed, "--summary", str(summary_path))
    return start_graph(processes, scenario, ["--connect", router], sim_args=sim_args)["sim"]


@pytest.mark.slow
def test_a_second_goal_preempts_the_first_is_driven_to_and_the_summary_follows_it(
    env, router, processes, tmp_path, capsys
):
    summary_path = tmp_path / "summary.json"
    with GraphWatcher.open(router) as watcher:
        results = Results(watcher)
        sim = real_time_graph(processes, router, "paper_no_obstacle", summary_path)
        watcher.wait_for_sim_time(2.0)
        sent = apfnav(env, "goal", "2.0", "1.0", "--wait", "--json", "--connect", router, "--timeout-s", "20")
        assert sent.returncode == 0, sent.stderr
        result = msgspec.json.decode(sent.stdout, type=dict)
        assert result["state"] == "succeeded" and len(result["waypoints"]) == 1
        assert sim.popen.wait(timeout=120) == 0
    summary = summary_from_json(summary_path.read_bytes())
    first, second = summary.goals
    assert first.state == "canceled" and first.reason == f"preempted by goal {second.goal_id}"
    assert results.of(first.goal_id).state == "canceled"  # the scenario's goal ended canceled, said so
    assert second.goal_id == result["goal_id"] and second.state == "succeeded"
    # Every figure follows the goal driven to, (2, 1), not the scenario's (4, 4.5).
    assert summary.outcome == "reached" and summary.final_position_error_m <= 0.05
    assert abs(summary.final_x - 2.0) <= 0.05 and abs(summary.final_y - 1.0) <= 0.05
    assert summary.time_to_goal_s == second.time_to_goal_s and second.time_to_goal_s > first.ended_at_s
    assert summary.path_ratio == second.path_ratio and 1.0 <= second.path_ratio < 2.0
    with capsys.disabled():
        print(
            f"\n[preempt] first canceled at {first.ended_at_s:.2f} s; second reached at {second.time_to_goal_s:.2f} s, "
            f"error {summary.final_position_error_m * 1000:.1f} mm, path ratio {second.path_ratio:.3f}"
        )


@pytest.mark.slow
def test_cancel_brings_the_robot_to_rest_within_half_a_second_and_ends_the_goal_canceled(
    env, router, processes, tmp_path, capsys
):
    summary_path = tmp_path / "summary.json"
    with GraphWatcher.open(router) as watcher:
        sim = real_time_graph(processes, router, "paper_no_obstacle", summary_path)
        watcher.wait_until(lambda w: w.samples and w.samples[-1][1] > 0.2, what="the robot at speed")
        canceled = apfnav(env, "goal", "--cancel", "--connect", router, "--timeout-s", "20")
        assert canceled.returncode == 0, canceled.stderr
        assert canceled.stdout.startswith("canceled ")
        assert sim.popen.wait(timeout=120) == 1  # not reached
        again = apfnav(env, "goal", "--cancel", "--connect", router, "--timeout-s", "20")
        assert again.returncode == 1 and "nothing canceled: no goal is active" in again.stderr
    summary = summary_from_json(summary_path.read_bytes())
    (goal,) = summary.goals
    assert summary.outcome == "canceled" and goal.state == "canceled"
    assert summary.sim_time_s - goal.ended_at_s <= 0.5  # the run ends once the robot is at rest
    stopped = [v for stamp, v in watcher.samples if stamp >= summary.sim_time_s - 1e-9]
    assert stopped and abs(stopped[0]) < 1e-3
    with capsys.disabled():
        print(f"\n[cancel] canceled at {goal.ended_at_s:.2f} s, at rest at {summary.sim_time_s:.2f} s (sim time)")


@pytest.mark.slow
def test_bad_goals_are_rejected_at_once_with_why_and_the_active_goal_goes_on(env, router, processes, tmp_path):
    scenario = tmp_path / "walled.toml"
    scenario.write_text(KEEPOUT_WITH_A_PILLAR)
    summary_path = tmp_path / "summary.json"
    with GraphWatcher.open(router):
        sim = real_time_graph(processes, router, str(scenario), summary_path, speed="4")
        goal = ("goal", "--connect", router, "--timeout-s", "20")
        for (x, y), why in {
            ("3.0", "2.5"): "inside keep-out zone 0",
            ("5.0", "4.0"): "inside an obstacle",
            ("9.0", "1.0"): "outside the workspace",
        }.items():
            refused = apfnav(env, *goal[:1], x, y, *goal[1:])
            assert refused.returncode == 1 and refused.stdout == "", refused.stderr
            assert f"goal rejected: ({float(x):g}, {float(y):g}) is {why}" in refused.stderr
        nan = apfnav(env, "goal", "nan", "1.0", *goal[1:])
        assert nan.returncode == 2 and "nan" in nan.stderr.lower()
        assert sim.popen.wait(timeout=120) == 0
    summary = summary_from_json(summary_path.read_bytes())
    assert summary.outcome == "reached" and len(summary.goals) == 1  # undisturbed: the scenario's goal only
    assert summary.keepout_violations == 0


KEEPOUT_WITH_A_PILLAR = """
name = "keepout_pillar"
robot_radius = 0.22
time_limit_s = 120.0
[workspace]
x_min = 0.0
x_max = 7.0
y_min = 0.0
y_max = 5.0
[start]
x = 0.6
y = 2.5
[goal]
x = 6.4
y = 2.5
[[obstacles]]
x = 5.0
y = 4.0
radius = 0.4
[[keepout]]
points = [[2.5, 1.2], [4.0, 1.2], [4.0, 3.8], [2.5, 3.8]]
"""


@pytest.mark.slow
def test_garbage_on_the_navigator_s_keys_during_a_mission_changes_nothing_and_is_counted(
    env, router, processes, tmp_path
):
    summary_path = tmp_path / "summary.json"
    garbage = [b"", b"\x00garbage", b"\xff" * 64, encode(Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0))]
    # Well-formed but wrong: a NaN-free goal with a bad id is refused by the decoder too.
    garbage.append(msgspec.msgpack.encode({"type": "NavigationGoal", "goal_id": "nope", "waypoints": []}))
    sent = 0
    with GraphWatcher.open(router) as watcher:
        sim_args = ("--lockstep", "--summary", str(summary_path))
        graph = start_graph(processes, "mission_square", ["--connect", router], sim_args=sim_args)
        watcher.wait_for_sim_time(1.0)
        session = watcher.transport.session
        for i in range(10_000):
            payload = garbage[i % len(garbage)]
            if i % 2:
                session.put(NAV.goal if i % 4 == 1 else NAV.cancel, payload)  # puts on queryable keys
            else:
                list(session.get(NAV.goal if i % 4 == 0 else NAV.cancel, payload=payload, timeout=1.0))
                sent += 1
        assert graph["sim"].popen.wait(timeout=240) == 0
        counted = watcher.wait_until(
            lambda w: w.status.get("navigator") and w.status["navigator"].rejected >= sent and w.status["navigator"],
            what="every garbage query counted",
        )
    assert counted.rejected >= sent
    summary = summary_from_json(summary_path.read_bytes())
    # Nothing changed: the mission in lockstep is the in-process reference's, bit for bit.
    assert motion_of(summary) == motion_of(run_in_process(load_scenario("mission_square"), GraphSettings()))
    assert [w.reached_at_s is not None for w in summary.waypoints] == [True] * 4


def test_a_mission_file_is_sent_as_one_goal_and_a_navigator_checks_it(env, router, processes, tmp_path):
    mission = tmp_path / "square.toml"
    mission.write_text(
        '[mission]\nmode = "through"\nloops = 2\n[[waypoints]]\nx = 5.0\ny = 1.0\n[[waypoints]]\nx = 5.0\ny = 5.0\n'
    )
    processes.start("navigator", apfnav_argv("navigator", "mission_square", "--no-mission", "--connect", router))
    sent = apfnav(env, "mission", str(mission), "--json", "--connect", router, "--timeout-s", "20")
    assert sent.returncode == 0, sent.stderr
    assert msgspec.json.decode(sent.stdout, type=dict)["accepted"] is True
    bad = tmp_path / "bad.toml"
    bad.write_text("[[waypoints]]\nx = 3.0\ny = 3.0\n")  # the pillar's centre
    refused = apfnav(env, "mission", str(bad), "--connect", router, "--timeout-s", "20")
    assert refused.returncode == 1 and "is inside an obstacle" in refused.stderr
    typo = tmp_path / "typo.toml"
    typo.write_text("[[waypoints]]\nx = 3.0\nyy = 3.0\n")
    assert apfnav(env, "mission", str(typo), "--connect", router).returncode == 2
