"""The bench's route section: planning time on square worlds, and the search libraries compared.

Planning is everything a (re)plan costs from an obstacle map: the grid (P1), its distance transform
(P2), the costs (P3) and the search (P4). The comparison runs each candidate search on the same
cost grid, which is how ``pyastar2d`` was chosen over scikit-image's ``MCP_Geometric``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from apfnav.common.messages import ObstacleMap, Workspace
from apfnav.services.apf.route import Grid, RouteConfig, clearance_m, plan_route, route_cost

#: (side m, target ms) at 0.05 m cells: issue 13's budgets.
ROUTE_SIZES = ((10.0, 20.0), (50.0, 300.0))
ROBOT_RADIUS_M = 0.22


def cluttered_world(side_m: float, seed: int) -> ObstacleMap:
    """A square with one circle (r 0.1–0.5 m) per 4 m² and a wall per 25 m², start and goal corners kept free."""
    rng = np.random.default_rng(seed)
    n = int(side_m * side_m / 4)
    xs, ys = rng.uniform(0, side_m, n), rng.uniform(0, side_m, n)
    keep = (np.hypot(xs - 0.5, ys - 0.5) > 1.5) & (np.hypot(xs - side_m + 0.5, ys - side_m + 0.5) > 1.5)
    walls = int(side_m * side_m / 25)
    x1, y1 = rng.uniform(1.5, side_m - 1.5, walls), rng.uniform(1.5, side_m - 1.5, walls)
    angle = rng.uniform(0, np.pi, walls)
    return ObstacleMap(
        workspace=Workspace(x_min=0.0, x_max=side_m, y_min=0.0, y_max=side_m),
        xs=xs[keep].tolist(),
        ys=ys[keep].tolist(),
        radii=rng.uniform(0.1, 0.5, int(keep.sum())).tolist(),
        wall_x1=x1.tolist(),
        wall_y1=y1.tolist(),
        wall_x2=(x1 + np.cos(angle)).tolist(),
        wall_y2=(y1 + np.sin(angle)).tolist(),
    )


def _plan(obstacle_map: ObstacleMap, side_m: float, config: RouteConfig) -> tuple[float, bool]:
    started = time.perf_counter()
    grid = Grid.from_map(obstacle_map, config.resolution_m)
    route = plan_route(clearance_m(grid), grid, (0.5, 0.5), (side_m - 0.5, side_m - 0.5), ROBOT_RADIUS_M, config)
    return (time.perf_counter() - started) * 1e3, route is not None


def _search_candidates(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> dict:
    """Each available C-backed search on ``cost``: ms (None when the library is not installed)."""
    import pyastar2d

    out: dict = {}
    started = time.perf_counter()
    pyastar2d.astar_path(cost, start, goal, allow_diagonal=True)
    out["pyastar2d A* (C++)"] = (time.perf_counter() - started) * 1e3
    try:
        from skimage.graph import MCP_Geometric
    except ImportError:
        out["scikit-image MCP_Geometric (Dijkstra)"] = None
    else:
        started = time.perf_counter()
        mcp = MCP_Geometric(np.where(np.isinf(cost), -1.0, cost), fully_connected=True)
        mcp.find_costs([start], [goal])
        mcp.traceback(goal)
        out["scikit-image MCP_Geometric (Dijkstra)"] = (time.perf_counter() - started) * 1e3
    return out


def routes(quick: bool) -> dict:
    config = RouteConfig()
    repeats = 3 if quick else 7
    planning, searches = [], []
    for side, target_ms in ROUTE_SIZES:
        seed = 0
        while True:  # a world with a route (random clutter can wall the goal in)
            world = cluttered_world(side, seed)
            if _plan(world, side, config)[1]:
                break
            seed += 1
        times = [_plan(world, side, config)[0] for _ in range(repeats)]
        grid = Grid.from_map(world, config.resolution_m)
        median = statistics.median(times)
        planning.append(
            {
                "world": f"{side:g} x {side:g} m",
                "cells": grid.shape[0] * grid.shape[1],
                "circles": len(world.xs),
                "walls": len(world.wall_x1),
                "median_ms": round(median, 2),
                "max_ms": round(max(times), 2),
                "target_ms": target_ms,
                "met": median <= target_ms,
            }
        )
        cost = route_cost(clearance_m(grid), ROBOT_RADIUS_M, config)
        start, goal = grid.cell(0.5, 0.5), grid.cell(side - 0.5, side - 0.5)
        cost[start], cost[goal] = 1.0, 1.0
        runs = [_search_candidates(cost, start, goal) for _ in range(repeats)]
        for name in runs[0]:
            values = [r[name] for r in runs if r[name] is not None]
            searches.append(
                {
                    "world": f"{side:g} x {side:g} m",
                    "search": name,
                    "median_ms": round(statistics.median(values), 2) if values else "not installed",
                }
            )
    return {"planning": planning, "search": searches}
