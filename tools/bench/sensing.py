"""Bench section "sensing": the lidar's ray cast and the planner's work in scan mode, median µs.

Worlds are random but seeded: circles (0.05–0.3 m) and 100 walls (0.3–1.5 m) in a 10 m square, the
robot in the middle. The planner figures use the corridor_walls scenario's scan from inside the
corridor beside the pillar: 175 returns within reach, 4 objects.
"""

from __future__ import annotations

import math

import numpy as np

from apfnav.common.messages import Odometry, Workspace
from apfnav.common.scan import place_scan
from apfnav.common.scenario import Circle, GoalSpec, Pose2D, Scenario, Wall, load_scenario
from apfnav.services.apf.core import scan_feed
from apfnav.services.graph import PlannerSettings, build_planner
from apfnav.services.sim.core import WaffleSim
from apfnav.services.sim.lidar import LidarModel
from apfnav.tools.bench.core import median_call_us

RAYCAST_CIRCLES = (10, 100, 1_000)
RAYCAST_TARGET_US = 200  # at 100 circles + 100 walls
PLANNER_TARGET_US = 60


def random_world(circles: int, walls: int = 100, side_m: float = 10.0, seed: int = 0) -> Scenario:
    rng = np.random.default_rng(seed)
    discs = [
        Circle(x=float(x), y=float(y), radius=float(r))
        for x, y, r in zip(
            rng.uniform(0, side_m, circles),
            rng.uniform(0, side_m, circles),
            rng.uniform(0.05, 0.3, circles),
            strict=True,
        )
    ]
    segments = []
    for _ in range(walls):
        x, y, a, length = rng.uniform(0, side_m), rng.uniform(0, side_m), rng.uniform(0, math.pi), rng.uniform(0.3, 1.5)
        segments.append(
            Wall(x1=float(x), y1=float(y), x2=float(x + length * math.cos(a)), y2=float(y + length * math.sin(a)))
        )
    return Scenario(
        name="bench",
        workspace=Workspace(0.0, side_m, 0.0, side_m),
        start=Pose2D(x=0.5, y=0.5),
        goal=GoalSpec(x=side_m - 0.5, y=side_m - 0.5),
        obstacles=discs,
        walls=segments,
    )


def raycast_rows(min_time_s: float) -> list[dict]:
    rows = []
    for n in RAYCAST_CIRCLES:
        model = LidarModel(random_world(n))
        us = median_call_us(lambda m=model: m.true_ranges(5.0, 5.0, 0.3), min_time_s=min_time_s)
        row = {"beams": model.config.beams, "circles": n, "walls": 100, "median_us": us}
        if n == 100:
            row |= {"target_us": RAYCAST_TARGET_US, "met": us <= RAYCAST_TARGET_US}
        rows.append(row)
    return rows


def planner_rows(min_time_s: float) -> list[dict]:
    """The planner from a full scan: placing it (5 Hz), a step with its obstacles (50 Hz), and both."""
    scenario = load_scenario("corridor_walls")
    sim = WaffleSim(scenario)
    sim.state.x, sim.state.y = 3.5, 1.5
    scan = sim.scan()
    pose = Odometry(stamp=0.0, x=3.5, y=1.5, theta=0.0)
    placed = place_scan(scan, pose, 0.85)

    def fresh() -> object:
        planner = build_planner(PlannerSettings(), scenario.robot_radius, scenario.goal_tolerance_m)
        planner.set_goal(scenario.goal_message())
        return planner

    stepping = fresh()
    feed = scan_feed(stepping)
    feed.on_scan(scan)
    feed.on_odom(pose)
    later = Odometry(stamp=0.02, x=3.5, y=1.5, theta=0.0)
    feed.on_odom(later)  # placed: the planner now holds the scan's obstacles
    stamps = iter(range(1, 1 << 30))

    def step() -> object:
        return stepping.step(Odometry(stamp=0.02 * next(stamps), x=3.5, y=1.5, theta=0.0))

    def place_and_step() -> object:
        planner = fresh_planners.pop()
        feed = scan_feed(planner)
        feed.on_scan(scan)
        feed.on_odom(pose)
        feed.on_odom(later)
        return planner.step(later)

    fresh_planners = [fresh() for _ in range(1 << 16)]
    place_us = median_call_us(lambda: place_scan(scan, pose, 0.85), min_time_s=min_time_s)
    step_us = median_call_us(step, min_time_s=min_time_s)
    both_us = median_call_us(place_and_step, min_time_s=min_time_s, repeats=5)
    by_map = fresh()
    by_map.set_obstacle_map(scenario.obstacle_map())
    map_stamps = iter(range(1, 1 << 30))
    map_us = median_call_us(
        lambda: by_map.step(Odometry(stamp=0.02 * next(map_stamps), x=3.5, y=1.5, theta=0.0)), min_time_s=min_time_s
    )
    return [
        {"work": "for reference: planner step from the map (1 circle, 2 walls)", "median_us": map_us},
        {
            "work": "place a scan (S1-S5), once per scan",
            "returns": len(placed.xs),
            "objects": len(placed.rep_xs),
            "median_us": place_us,
        },
        {"work": "planner step with the scan's obstacles, every odometry", "median_us": step_us},
        {
            "work": "a full scan in, desired pose out (both)",
            "median_us": both_us,
            "target_us": PLANNER_TARGET_US,
            "met": both_us <= PLANNER_TARGET_US,
        },
        {"work": "per control step at 5 Hz scans, 50 Hz odometry", "median_us": round(step_us + place_us / 10, 3)},
    ]


def sensing(quick: bool) -> dict:
    min_time_s = 0.1 if quick else 0.5
    return {"raycast": raycast_rows(min_time_s), "planner_from_scan": planner_rows(min_time_s)}
