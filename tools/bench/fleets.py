"""Random fleets for tests and the scale benchmark: seeded, so every run and every machine gets the same one.

Starts and goals are drawn uniformly in a square whose side grows with √count (about 5 m² a robot),
each at least ``spacing_m`` from the others of its kind and ``min_travel_m`` from its own start, so
every robot has somewhere to go and paths cross at random.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from apfnav.common.messages import Workspace
from apfnav.common.scenario import Expected, Fleet, GoalSpec, MissionSpec, Pose2D, RobotSpec, WaypointSpec

AREA_PER_ROBOT_M2 = 5.0


def _spaced_points(rng: np.random.Generator, count: int, low: float, high: float, spacing_m: float) -> np.ndarray:
    points = np.empty((0, 2))
    for _ in range(200 * count):
        if len(points) == count:
            return points
        p = rng.uniform(low, high, size=2)
        if not len(points) or np.min(np.hypot(*(points - p).T)) >= spacing_m:
            points = np.vstack([points, p])
    raise ValueError(f"cannot place {count} robots {spacing_m} m apart in a {high - low:.1f} m square")


def random_fleet(count: int, seed: int, *, spacing_m: float = 1.0, min_travel_m: float = 2.0) -> Fleet:
    """``count`` robots with random starts, headings and goals in one open square (no obstacles)."""
    rng = np.random.default_rng(seed)
    side = max(4.0, math.sqrt(AREA_PER_ROBOT_M2 * count))
    margin = 0.5
    starts = _spaced_points(rng, count, margin, side - margin, spacing_m)
    goals = np.empty((0, 2))
    for start in starts:
        for _ in range(10_000):
            g = rng.uniform(margin, side - margin, size=2)
            far = np.hypot(*(g - start)) >= min_travel_m
            if far and (not len(goals) or np.min(np.hypot(*(goals - g).T)) >= spacing_m):
                goals = np.vstack([goals, g])
                break
        else:
            raise ValueError(f"cannot place {count} goals {spacing_m} m apart")
    headings = rng.uniform(-math.pi, math.pi, size=count)
    robots = [
        RobotSpec(
            name=f"r{i + 1}",
            start=Pose2D(round(float(s[0]), 3), round(float(s[1]), 3), round(float(h), 4)),
            goal=GoalSpec(round(float(g[0]), 3), round(float(g[1]), 3)),
        )
        for i, (s, g, h) in enumerate(zip(starts, goals, headings, strict=True))
    ]
    return Fleet(
        name=f"fleet_random{count}",
        description=f"{count} robots, random starts and goals (seed {seed}) in an open {side:.1f} m square.",
        workspace=Workspace(0.0, round(side, 3), 0.0, round(side, 3)),
        robots=robots,
        time_limit_s=180.0,
        expected=Expected(outcome="reached", min_clearance_m=0.02),
    )


def shuttling(fleet: Fleet, loops: int) -> Fleet:
    """``fleet`` with each robot driving to its goal and back to its start, ``loops`` times (a mission of
    its own): a fleet that keeps moving until the time limit."""
    robots = []
    for robot in fleet.robots:
        goal = fleet.member(robot.name).goal  # a mission's: its last waypoint
        there_and_back = [WaypointSpec(goal.x, goal.y), WaypointSpec(robot.start.x, robot.start.y)]
        robots.append(
            msgspec.structs.replace(robot, goal=None, mission=MissionSpec(loops=loops), waypoints=there_and_back)
        )
    return msgspec.structs.replace(fleet, name=f"{fleet.name}_shuttling", robots=robots)


def fleet_toml(fleet: Fleet) -> str:
    """The fleet as a scenario file (what ``apfnav run FILE`` reads back to the same :class:`Fleet`)."""
    ws = fleet.workspace
    lines = [
        f"name = {fleet.name!r}".replace("'", '"'),
        f"description = {msgspec.json.encode(fleet.description).decode()}",
        f"robot_radius = {fleet.robot_radius}",
        f"time_limit_s = {fleet.time_limit_s}",
        "",
        "[workspace]",
        f"x_min = {ws.x_min}\nx_max = {ws.x_max}\ny_min = {ws.y_min}\ny_max = {ws.y_max}",
    ]
    for robot in fleet.robots:
        s, g = robot.start, robot.goal
        lines += ["", "[[robots]]", f'name = "{robot.name}"', f"start = {{ x = {s.x}, y = {s.y}, theta = {s.theta} }}"]
        if g is not None:
            lines.append(f"goal = {{ x = {g.x}, y = {g.y} }}")
        if robot.mission is not None:
            lines += ["[robots.mission]", f'mode = "{robot.mission.mode}"', f"loops = {robot.mission.loops}"]
        for w in robot.waypoints:
            lines += ["[[robots.waypoints]]", f"x = {w.x}", f"y = {w.y}"]
    if fleet.expected is not None:
        e = fleet.expected
        lines += ["", "[expected]", f'outcome = "{e.outcome}"', f"min_clearance_m = {e.min_clearance_m}"]
        lines.append(f"goal_tolerance_m = {e.goal_tolerance_m}")
    return "\n".join(lines) + "\n"


def scale_fleet(
    count: int, seed: int = 7, spacing_m: float = 1.2, travel_m: float = 19.0, crossing: bool = True
) -> Fleet:
    """``count`` robots in a square block that drive ``travel_m`` across to a block of goals, each row's
    goals shuffled so paths cross (``crossing``; else each row drives straight across): at 0.26 m/s nobody
    arrives within a minute, so a 60 s run is all traffic."""
    side = math.ceil(math.sqrt(count))
    rng = np.random.default_rng(seed)
    robots = []
    for i in range(count):
        row, col = divmod(i, side)
        goal_row = row if count < 4 or not crossing else int(rng.integers(0, math.ceil(count / side)))
        robots.append((row, col, goal_row))
    taken: set[tuple[int, int]] = set()
    specs = []
    for i, (row, col, goal_row) in enumerate(robots):
        while (goal_row, col) in taken:  # one goal per cell
            goal_row = (goal_row + 1) % math.ceil(count / side)
        taken.add((goal_row, col))
        x, y = 1.0 + col * spacing_m, 1.0 + row * spacing_m
        gx, gy = 1.0 + travel_m + col * spacing_m, 1.0 + goal_row * spacing_m
        specs.append(RobotSpec(name=f"r{i + 1}", start=Pose2D(x, y, 0.0), goal=GoalSpec(gx, gy)))
    width = 2.0 + travel_m + side * spacing_m
    height = 2.0 + math.ceil(count / side) * spacing_m
    return Fleet(
        name=f"fleet_scale{count}",
        description=f"{count} robots drive {travel_m:g} m across an open floor to shuffled goals.",
        workspace=Workspace(0.0, round(width, 3), 0.0, round(height, 3)),
        robots=specs,
        time_limit_s=60.0,
    )
