"""`apfnav bench --quick` as a smoke test: it completes and produces every section (timings are not judged).

It runs the whole suite twice (both profiles, every obstacle source) through processes, several minutes
on 2 cores, so it is not part of the default `pytest`: CI runs it on its own, `pytest -m bench`.
"""

import json
import subprocess
import sys

import pytest

from apfnav.common.scenario import bundled_scenario_names, load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.bench]


def test_quick_bench_completes_with_every_section(env, tmp_path):
    out = tmp_path / "bench.json"
    done = subprocess.run(
        [sys.executable, "-m", "apfnav", "bench", "--quick", "--summary", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads(out.read_text())
    sections = results["sections"]
    expected = {
        "transport",
        "control_loop",
        "pacing",
        "lockstep",
        "sweep",
        "apf",
        "big_worlds",
        "startup",
        "sensing",
        "routes",
        "codec",
        "navigation",
        "fleets",
    }
    assert set(sections) == expected
    assert [row["jobs"] for row in sections["sweep"]["rows"]] == [1, 2]
    assert all(row["episodes"] == 12 for row in sections["sweep"]["rows"])  # quick: 2 scenarios x 3 x 2
    assert sections["lockstep"]["composed_steps_per_s"] > 0 and sections["lockstep"]["handlers"]["apf"] is not None
    assert all(block["n"] > 0 for block in sections["transport"].values())
    assert sections["control_loop"]["apfnav"]["n"] > 0 and sections["control_loop"]["bare"]["n"] > 0
    cpu = sections["control_loop"]["cpu"]
    assert set(cpu["apfnav_%"]) >= {"sim", "apf", "lyapunov"} and cpu["ratio"] > 0
    assert sections["lockstep"]["bare_navigator_steps_per_s"] > 0
    assert sections["lockstep"]["apfnav_steps_per_s"] > 0 and sections["lockstep"]["bare_steps_per_s"] > 0
    assert [row["obstacles"] for row in sections["apf"]] == [1, 10, 100, 1000, 10000, 100000]
    assert {row["message"] for row in sections["codec"]} >= {"Odometry", "Twist", "DesiredPose"}
    fleets = sections["fleets"]
    quick_fleets = [("fleet_cross4", "lockstep"), ("fleet_swap2", "lockstep")]
    assert [(r["scenario"], r["clock"]) for r in fleets["suite"]] == quick_fleets
    assert all(r["outcome"] == "reached" and r["robot_contacts"] == 0 for r in fleets["suite"])
    assert [r["robots"] for r in fleets["scale"]["realtime"]] == [1, 10] and fleets["scale"]["realtime"][0]["steps"] > 0
    assert all(r["robot_steps_per_s"] > 0 for r in fleets["scale"]["lockstep"])
    big = sections["big_worlds"]
    assert {(r["profile"], r["outcome"]) for r in big["rows"]} == {("smooth", "timeout"), ("paper", "timeout")}
    assert min(r["circles"] for r in big["rows"]) == 1 and max(r["circles"] for r in big["rows"]) > 500
    assert all(r["planner p50_us"] > 0 and r["controller p50_us"] > 0 for r in big["rows"])
    assert len(big["ratios"]) == 8
    startup = sections["startup"]["rows"]
    assert [r["graph"] for r in startup] == ["separate processes", "composed (one process)"]
    assert all(r["to first step, median s"] > 0 and r["runs that did not end"] == 0 for r in startup)
    suite = [load_scenario(name) for name in bundled_scenario_names()]
    # Every mode of every scenario, both profiles, lockstep.
    assert len(sections["navigation"]["rows"]) == 2 * sum(len(s.expected.modes) for s in suite)
    assert {row["profile"] for row in sections["navigation"]["rows"]} == {"smooth", "paper"}
    assert [row["world"] for row in sections["routes"]["planning"]] == ["10 x 10 m", "50 x 50 m"]
    assert all(row["median_ms"] > 0 for row in sections["routes"]["planning"])
    assert {row["search"] for row in sections["routes"]["search"]} >= {"pyastar2d A* (C++)"}
    assert [row["circles"] for row in sections["sensing"]["raycast"]] == [10, 100, 1000]
    assert all(row["median_us"] > 0 for row in sections["sensing"]["planner_from_scan"])
    for heading in (
        "Transport floor",
        "Control-loop latency",
        "Lockstep throughput",
        "APF force",
        "Big worlds",
        "Start-up",
        "Sensing",
        "Routes",
        "Codec",
        "Real-time pacing",
        "Navigation quality",
        "Fleets",
    ):
        assert heading in done.stdout
