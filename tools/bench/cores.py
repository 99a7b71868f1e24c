"""The bench's core sections: what a step costs in a big world against the paper's, and start-up.

- ``big_worlds``: the in-process loop (:func:`~apfnav.services.graph.run_in_process`, lockstep, no
  transport) on ``paper_obstacle``, and on the same scene in a corner of a 50 x 50 m world with some 600
  circles and 100 walls beyond the cores' reach (:func:`big_world`), in both profiles; each step's planner
  (odometry, and scan when one came, to the desired pose) and controller (desired pose to the command, with
  its collision monitor) timed as the shells call them. The first second is left out: a world's first route
  is planned then.
- ``startup``: ``apfnav run --lockstep`` from the command to the first command on ``robot/cmd_vel`` (every
  process started, connected and through its first step), and to the end of the run. The run is given a
  router the bench started (so the bench can listen), and the router's own start, which ``apfnav run``
  waits for before anything else, is added.
"""

from __future__ import annotations

import json
import re
import statistics
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec

from apfnav.common.processes import ProcessGroup, apfnav_argv
from apfnav.common.scenario import Scenario, load_scenario, parse_scenario
from apfnav.common.service import LOG_LEVEL_ENV
from apfnav.common.settings import PROFILES
from apfnav.services.graph import GraphSettings, RobotLoop, run_in_process
from apfnav.tools.bench.core import ratio
from apfnav.tools.bench.routes import cluttered_world

#: Issue 24's budget: a step in the big world costs at most this many times the paper sphere's.
BIG_WORLD_TARGET = 1.5
STARTUP_TARGET_S = 1.5
BIG_SIDE_M = 50.0
#: Leave out of the means: the first plan of a world's route falls in it.
WARM_UP_S = 1.0
#: The clutter keeps this far beyond the paper's workspace: beyond any core's reach.
CLEAR_M = 3.0


def big_world(seed: int = 0) -> Scenario:
    """``paper_obstacle`` in a corner of the routes bench's cluttered 50 x 50 m square (a circle per 4 m², a
    wall per 25 m²), the clutter kept :data:`CLEAR_M` beyond the paper's workspace: the robot meets what it
    meets there, among some 600 circles and 100 walls."""
    paper = load_scenario("paper_obstacle")
    m = cluttered_world(BIG_SIDE_M, seed)
    ws = paper.workspace
    far_x, far_y = ws.x_max + CLEAR_M, ws.y_max + CLEAR_M
    circles = [
        {"x": x, "y": y, "radius": r}
        for x, y, r in zip(m.xs, m.ys, m.radii, strict=True)
        if x - r > far_x or y - r > far_y
    ]
    walls = [
        {"x1": a, "y1": b, "x2": c, "y2": d}
        for a, b, c, d in zip(m.wall_x1, m.wall_y1, m.wall_x2, m.wall_y2, strict=True)
        if min(a, c) > far_x or min(b, d) > far_y
    ]
    raw = {
        **msgspec.to_builtins(paper),
        "name": f"paper_obstacle-in-{BIG_SIDE_M:g}-m-clutter",
        "description": "generated: paper_obstacle in a corner of the routes bench's cluttered square",
        "workspace": {"x_min": ws.x_min, "x_max": BIG_SIDE_M, "y_min": ws.y_min, "y_max": BIG_SIDE_M},
        "obstacles": [*msgspec.to_builtins(paper.obstacles), *circles],
        "walls": walls,
    }
    return parse_scenario(json.dumps(raw), raw["name"], "json")


@dataclass
class StepTimes:
    """Per step, sim time and the seconds each timed call took (one robot)."""

    planner: list[tuple[float, float]] = field(default_factory=list)
    controller: list[tuple[float, float]] = field(default_factory=list)

    def time(self, loop: RobotLoop) -> None:
        """Wrap the calls the shells make: the planner's scan and odometry, the controller's desired pose."""
        stamp = [0.0]
        scan_s = [0.0]

        def timed(call: Callable, into: list | None) -> Callable:
            def run(message: object) -> object:
                started = time.perf_counter()
                answer = call(message)
                took = time.perf_counter() - started
                if into is None:  # the scan: counted with the odometry that places it
                    scan_s[0] += took
                else:
                    stamp[0] = getattr(message, "stamp", stamp[0])
                    into.append((stamp[0], took + scan_s[0] if into is self.planner else took))
                    if into is self.planner:
                        scan_s[0] = 0.0
                return answer

            return run

        planning, matcher = loop.planning, loop.matcher
        planning.on_scan = timed(planning.on_scan, None)  # type: ignore[method-assign]
        planning.on_odom = timed(planning.on_odom, self.planner)  # type: ignore[method-assign]
        matcher.on_desired = timed(matcher.on_desired, self.controller)  # type: ignore[method-assign]


def _figures(samples: list[tuple[float, float]]) -> dict:
    steady = sorted(took for stamp, took in samples if stamp >= WARM_UP_S) or [0.0]
    return {
        "p50_us": round(statistics.median(steady) * 1e6, 1),
        "p90_us": round(steady[int(0.9 * (len(steady) - 1))] * 1e6, 1),
        "mean_us": round(statistics.fmean(steady) * 1e6, 1),
    }


def _timed_run(scenario: Scenario, profile: str) -> dict:
    times = StepTimes()
    settings = GraphSettings.of_profile(profile)  # type: ignore[arg-type]
    summary = run_in_process(scenario, settings, prepare=lambda _name, loop: times.time(loop))
    return {
        "steps": summary.steps,
        "outcome": summary.outcome,
        "time_to_goal_s": summary.time_to_goal_s,
        "planner": _figures(times.planner),
        "controller": _figures(times.controller),
        "steps_per_s": summary.steps_per_s,
    }


def _median_run(runs: list[dict]) -> dict:
    """One run's figures, each the median of those runs' (the rest as the first run's)."""
    merged = dict(runs[0])
    for part in ("planner", "controller"):
        merged[part] = {k: round(statistics.median(r[part][k] for r in runs), 1) for k in runs[0][part]}
    return merged


def big_worlds(quick: bool) -> dict:
    """Per-step planner and controller time, paper sphere against the big world, both profiles (default source)."""
    limit = 6.0 if quick else 120.0
    big = big_world()
    worlds = {
        "paper_obstacle": msgspec.structs.replace(load_scenario("paper_obstacle"), time_limit_s=limit),
        "paper_obstacle in 50 x 50 m clutter": msgspec.structs.replace(big, time_limit_s=limit),
    }
    rows, ratios = [], []
    for profile in PROFILES:
        # Interleaved, and each figure the median of its repeats: the machine's drift falls on both worlds.
        times = range(1 if quick else 3)
        repeats = [{name: _timed_run(world, profile) for name, world in worlds.items()} for _ in times]
        runs = {name: _median_run([r[name] for r in repeats]) for name in worlds}
        for name, world in worlds.items():
            run = runs[name]
            rows.append(
                {
                    "profile": profile,
                    "world": name,
                    "circles": len(world.obstacles),
                    "walls": len(world.walls),
                    "steps": run["steps"],
                    "outcome": run["outcome"],
                    "time_to_goal_s": run["time_to_goal_s"],
                    **{f"planner {k}": v for k, v in run["planner"].items()},
                    **{f"controller {k}": v for k, v in run["controller"].items()},
                }
            )
        small, large = runs["paper_obstacle"], runs["paper_obstacle in 50 x 50 m clutter"]
        for part in ("planner", "controller"):
            for figure in ("p50_us", "mean_us"):
                value = ratio(large[part][figure], small[part][figure])
                ratios.append(
                    {
                        "profile": profile,
                        "core": part,
                        "figure": figure.removesuffix("_us"),
                        "big ÷ paper": value,
                        "target": f"≤ {BIG_WORLD_TARGET}",
                        "met": value is not None and value <= BIG_WORLD_TARGET,
                    }
                )
    return {"rows": rows, "ratios": ratios, "sim_s": limit, "warm_up_s": WARM_UP_S}


def _first_step_s(env: dict, extra: list[str], timeout_s: float) -> dict:
    """One ``apfnav run paper_obstacle --lockstep`` as a user types it (it starts its own router): seconds to
    the first step (the sim's or the composed graph's log line saying it runs: priming is over, odometry 0
    has its command) and to its end, read off its stderr as the lines come."""
    marks: dict[str, float] = {}
    argv = apfnav_argv("run", "paper_obstacle", "--lockstep", "--quiet", *extra)
    env = env | {LOG_LEVEL_ENV: "INFO"}  # for the line that says the sim runs
    with ProcessGroup(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) as group:
        started = time.perf_counter()
        run = group.start("run", argv)

        def read() -> None:
            for line in run.popen.stderr:  # type: ignore[union-attr]
                if _FIRST_STEP.search(line.decode(errors="replace")):
                    marks.setdefault("first", time.perf_counter() - started)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            run.popen.wait(timeout=timeout_s)
            marks["whole"] = time.perf_counter() - started
        except subprocess.TimeoutExpired:  # counted as a run that did not end; the group stops it
            pass
        reader.join(timeout=5.0)
    return {
        "to_first_step_s": _rounded(marks.get("first"), 3),
        "whole_run_s": _rounded(marks.get("whole"), 2),
    }


#: The sim's (or the composed graph's) log line as priming ends: odometry 0 has its command, steps begin.
_FIRST_STEP = re.compile(r" (sim|composed) INFO state running")


def _rounded(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)


def startup(env: dict, quick: bool) -> dict:
    """``apfnav run --lockstep`` start-up, median of a few runs (the separate processes, and composed)."""
    repeats = 2 if quick else 5
    rows = []
    for label, extra in (("separate processes", []), ("composed (one process)", ["--composed"])):
        runs = [_first_step_s(env, extra, 120.0) for _ in range(repeats)]
        firsts = [r["to_first_step_s"] for r in runs if r["to_first_step_s"] is not None]
        ended = [r["whole_run_s"] for r in runs if r["whole_run_s"] is not None]
        median = round(statistics.median(firsts), 3) if firsts else None
        rows.append(
            {
                "graph": label,
                "runs": repeats,
                "to first step, median s": median,
                "max s": max(firsts) if firsts else None,
                "whole run, median s": round(statistics.median(ended), 2) if ended else None,
                "runs that did not end": repeats - len(ended),
                "target s": STARTUP_TARGET_S,
                "met": median is not None and median <= STARTUP_TARGET_S,
            }
        )
    return {"rows": rows}
