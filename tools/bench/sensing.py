"""Bench section "sensing": the lidar's ray cast and the planner's work in scan mode, median µs.

Worlds are random but seeded: circles (0.05–0.3 m) and 100 walls (0.3–1.5 m) in a 10 m square, the
robot in the middle. The planner figures use the corridor_walls scenario's scan from inside the
corridor beside the pillar: 175 returns within reach, 4 objects.
"""

from __future__ import annotations

import math

import numpy as np

from apfnav.common.messages import Odometry, Workspace
from apfnav.common.obstacles import Obstacles
from apfnav.common.scan import place_prepared, prepare_scan, world_changed
from apfnav.common.scenario import Circle, GoalSpec, Pose2D, Scenario, Wall, load_scenario
from apfnav.services.apf.core import PlannerSettings, scan_reach_m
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
    """The planner from a full scan: the scan's arrival (5 Hz) and the odometry handler (50 Hz)."""
    scenario = load_scenario("corridor_walls")
    sim = WaffleSim(scenario)
    sim.state.x, sim.state.y = 3.5, 1.5
    scan = sim.scan()
    pose = Odometry(stamp=0.0, x=3.5, y=1.5, theta=0.0)
    planner = PlannerSettings().planner(scenario.robot_radius, scenario.goal_tolerance_m)
    planner.set_goal(scenario.goal_message())
    reach = scan_reach_m(planner.config)
    prepared = prepare_scan(scan, reach)
    placed = place_prepared(prepared, pose)
    stamps = iter(range(1, 1 << 30))

    def odometry() -> Odometry:
        return Odometry(stamp=0.02 * next(stamps), x=3.5, y=1.5, theta=0.0)

    def place_and_step() -> object:
        # What the odometry handler does on the step after a scan: rotate it into the world, step.
        fresh = place_prepared(prepared, pose)
        planner.set_obstacles(Obstacles.none(planner.config.robot_radius_m).with_layer(planner.scan_circles(fresh)))
        return planner.step(odometry())

    arrival_us = median_call_us(lambda: prepare_scan(scan, reach), min_time_s=min_time_s)
    change_us = median_call_us(lambda: world_changed(placed.xs, placed.ys, *placed.wide_world()), min_time_s=min_time_s)
    both_us = median_call_us(place_and_step, min_time_s=min_time_s)
    step_us = median_call_us(lambda: planner.step(odometry()), min_time_s=min_time_s)
    by_map = PlannerSettings().planner(scenario.robot_radius, scenario.goal_tolerance_m)
    by_map.set_goal(scenario.goal_message())
    by_map.set_obstacle_map(scenario.obstacle_map())
    map_us = median_call_us(lambda: by_map.step(odometry()), min_time_s=min_time_s)
    return [
        {"work": "for reference: planner step from the map (1 circle, 2 walls)", "median_us": map_us},
        {
            "work": "scan arrives: (S1)-(S4) in the body frame, once per scan",
            "returns": len(placed.xs),
            "objects": len(placed.rep_xs),
            "median_us": arrival_us,
        },
        {"work": "scan arrives: (S5) world change, once per scan", "median_us": change_us},
        {
            "work": "odometry after a scan: place it, step (a full scan's obstacles)",
            "median_us": both_us,
            "target_us": PLANNER_TARGET_US,
            "met": both_us <= PLANNER_TARGET_US,
        },
        {"work": "odometry between scans: step", "median_us": step_us},
        {
            "work": "per control step, averaged (5 Hz scans, 50 Hz odometry)",
            "median_us": round((arrival_us + change_us + both_us + 9 * step_us) / 10, 3),
        },
    ]


def sensing(quick: bool) -> dict:
    min_time_s = 0.1 if quick else 0.5
    return {"raycast": raycast_rows(min_time_s), "planner_from_scan": planner_rows(min_time_s)}
