"""Worlds nobody tuned for: seeded generators of three families, each world checked solvable on the
route grid (P1)-(P4) before any run.

- ``circles``: random circle fields of a given density (fraction of the area covered), radii
  0.15-0.6 m, in a 10 m x 6 m hall, start on the left and goal on the right;
- ``forest``: cellular-automaton forests of 0.15 m cylinders, built the way the BARN benchmark
  builds its worlds (Perille et al. 2020): a random fill of a cell grid, a few smoothing steps
  (a cell is occupied when 5 or more of its 3x3 neighbourhood are), a winding free corridor from
  below to beyond, start below and goal beyond;
- ``rooms``: rooms in a row of 2-4, joined by doors in their walls at random heights, some
  narrower than the body (those worlds are unsolvable, and must say ``unreachable``).

Every world is a plain scenario (:class:`~apfnav.common.scenario.Scenario`), its name saying how to
make it again: ``<family>-<density or variant>-<seed>``. :func:`solvable` says whether a route
exists for the body, as the planner's grid sees it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from apfnav.common.scenario import Scenario, parse_scenario
from apfnav.services.apf.route import Grid, RouteConfig, clearance_m, plan_route

ROBOT_RADIUS_M = 0.22
#: Circle-field densities (covered fraction of the hall).
DENSITIES = (0.05, 0.10, 0.15, 0.20)
#: Forest fill probabilities before smoothing (after it, 5-30 % of the cells stay occupied).
FILLS = (0.40, 0.45, 0.50)
FOREST_CELL_M = 0.15
#: Door widths of the rooms family: the body's 0.44 m and its passage room (P3) need 0.61 m.
DOORS_M = (0.4, 0.8, 1.0)


@dataclass(frozen=True)
class WorldSpec:
    """How to make one world again: its family, variant (density, fill or door width) and seed."""

    family: str
    variant: float
    seed: int

    @property
    def name(self) -> str:
        return f"{self.family}-{self.variant:g}-{self.seed}"


def _scenario(spec: WorldSpec, raw: dict) -> Scenario:
    raw = {
        "name": spec.name,
        "description": f"generated: {spec.family} {spec.variant:g}, seed {spec.seed}",
        "robot_radius": ROBOT_RADIUS_M,
        **raw,
    }
    return parse_scenario(json.dumps(raw), spec.name, "json")


def _clear_of(x: float, y: float, points: list[tuple[float, float]], room: float) -> bool:
    return all(math.hypot(x - px, y - py) >= room for px, py in points)


def circles_world(spec: WorldSpec) -> Scenario:
    """A 10 m x 6 m hall with circles covering ``spec.variant`` of its area (none on the start or goal)."""
    rng = np.random.default_rng(spec.seed)
    width, height = 10.0, 6.0
    start, goal = (0.7, rng.uniform(1.0, height - 1.0)), (width - 0.7, rng.uniform(1.0, height - 1.0))
    covered, circles = 0.0, []
    for _ in range(10_000):
        if covered >= spec.variant * width * height:
            break
        r = float(rng.uniform(0.15, 0.6))
        x, y = float(rng.uniform(r, width - r)), float(rng.uniform(r, height - r))
        if _clear_of(x, y, [start, goal], r + ROBOT_RADIUS_M + 0.15) and all(
            math.hypot(x - cx, y - cy) >= r + cr for cx, cy, cr in circles
        ):
            circles.append((x, y, r))
            covered += math.pi * r * r
    return _scenario(
        spec,
        {
            "time_limit_s": 120.0,
            "workspace": {"x_min": 0.0, "x_max": width, "y_min": 0.0, "y_max": height},
            "start": {"x": start[0], "y": start[1], "theta": 0.0},
            "goal": {"x": goal[0], "y": goal[1]},
            "obstacles": [{"x": x, "y": y, "radius": r} for x, y, r in circles],
        },
    )


def forest_world(spec: WorldSpec) -> Scenario:
    """A BARN-style forest: a 30 x 30 grid of 0.15 m cells filled at random with probability
    ``spec.variant``, smoothed four times, a winding 1.05 m corridor carved from below to beyond; every
    occupied cell a 0.15 m cylinder (radius 0.075 m). Start below the forest, goal beyond it."""
    rng = np.random.default_rng(spec.seed)
    n, cell = 30, FOREST_CELL_M
    filled = rng.random((n, n)) < spec.variant
    for _ in range(4):  # cellular-automaton smoothing: the majority of the 3x3 neighbourhood
        padded = np.pad(filled, 1)
        count = sum(padded[1 + di : n + 1 + di, 1 + dj : n + 1 + dj] for di in (-1, 0, 1) for dj in (-1, 0, 1))
        filled = count >= 5
    # A winding corridor seven cells (1.05 m) wide, bottom row to top row: where it steps sideways, the
    # way between the cylinders narrows to about 0.70 m, 0.13 m each side of the 0.44 m body (more than
    # the route's passage room, P3).
    col = n // 2
    for row in range(n):
        filled[row, max(0, col - 3) : col + 4] = False
        col = int(np.clip(col + rng.integers(-1, 2), 4, n - 4))
    side = n * cell
    margin = 1.0
    rows, cols = np.nonzero(filled)
    obstacles = [
        {"x": (j + 0.5) * cell, "y": margin + (i + 0.5) * cell, "radius": cell / 2}
        for i, j in zip(rows, cols, strict=True)
    ]
    return _scenario(
        spec,
        {
            "time_limit_s": 120.0,
            "workspace": {"x_min": 0.0, "x_max": side, "y_min": 0.0, "y_max": side + 2 * margin},
            "start": {"x": side / 2, "y": margin / 2, "theta": math.pi / 2},
            "goal": {"x": side / 2, "y": side + 1.5 * margin},
            "obstacles": obstacles,
        },
    )


def rooms_world(spec: WorldSpec) -> Scenario:
    """2-4 rooms of 3 m x 4 m in a row, each inner wall with one door of width ``spec.variant`` at a
    random height; start in the first room, goal in the last."""
    rng = np.random.default_rng(spec.seed)
    count = int(rng.integers(2, 5))
    room_w, height = 3.0, 4.0
    walls = []
    for k in range(1, count):
        x = k * room_w
        low = float(rng.uniform(0.3, height - 0.3 - spec.variant))
        walls.append({"x1": x, "y1": 0.0, "x2": x, "y2": low})
        walls.append({"x1": x, "y1": low + spec.variant, "x2": x, "y2": height})
    return _scenario(
        spec,
        {
            "time_limit_s": 60.0 * count,
            "workspace": {"x_min": 0.0, "x_max": count * room_w, "y_min": 0.0, "y_max": height},
            "start": {"x": 0.8, "y": float(rng.uniform(0.8, height - 0.8)), "theta": 0.0},
            "goal": {"x": count * room_w - 0.8, "y": float(rng.uniform(0.8, height - 0.8))},
            "walls": walls,
        },
    )


FAMILIES = {"circles": (circles_world, DENSITIES), "forest": (forest_world, FILLS), "rooms": (rooms_world, DOORS_M)}


def world_specs(per_variant: int, first_seed: int = 1) -> Iterator[WorldSpec]:
    """``per_variant`` seeds of every family's every variant (4 + 3 + 3 variants: 10 per seed)."""
    for family, (_, variants) in FAMILIES.items():
        for variant in variants:
            for seed in range(first_seed, first_seed + per_variant):
                yield WorldSpec(family, variant, seed)


def make_world(spec: WorldSpec) -> Scenario:
    return FAMILIES[spec.family][0](spec)


def solvable(scenario: Scenario, config: RouteConfig | None = None) -> bool:
    """Whether the route grid (P1)-(P4) holds a route for the body from the start to the goal."""
    config = config or RouteConfig()
    grid = Grid.from_map(scenario.obstacle_map(), config.resolution_m)
    start, goal = (scenario.start.x, scenario.start.y), (scenario.goal.x, scenario.goal.y)
    return plan_route(clearance_m(grid), grid, start, goal, scenario.robot_radius, config) is not None


def write_world(scenario: Scenario, folder: Path) -> Path:
    """The world as a JSON scenario file in ``folder`` (what a test or ``apfnav run`` loads again)."""
    path = folder / f"{scenario.name}.json"
    path.write_bytes(msgspec.json.encode(scenario))
    return path


# -- the bench section ---------------------------------------------------------------------------
MODES = ("map", "scan", "layered")
#: Seeds per variant: 30 (10 variants: 300 worlds) for the full bench, 1 for --quick.
SEEDS_FULL, SEEDS_QUICK = 30, 1


def run_world(task: tuple[WorldSpec, str]) -> dict:
    """One world in one mode, the default profile, the in-process lockstep loop: its row."""
    from apfnav.services.graph import GraphSettings, run_in_process

    spec, mode = task
    scenario = make_world(spec)
    summary = run_in_process(scenario, GraphSettings(obstacles=mode))
    return {
        "world": spec.name,
        "family": spec.family,
        "mode": mode,
        "solvable": solvable(scenario),
        "outcome": summary.outcome,
        "time_s": summary.time_to_goal_s,
        "min_clearance_m": summary.min_clearance_m,
    }


def world_table(rows: list[dict]) -> list[dict]:
    """By family and mode: worlds solvable and not, success on the solvable (reached), the unsolvable
    said ``unreachable``, stalls, median time to goal and the least clearance."""
    table = []
    for family in FAMILIES:
        for mode in MODES:
            mine = [r for r in rows if r["family"] == family and r["mode"] == mode]
            if not mine:
                continue
            good = [r for r in mine if r["solvable"]]
            bad = [r for r in mine if not r["solvable"]]
            times = sorted(r["time_s"] for r in good if r["time_s"] is not None)
            clearances = [r["min_clearance_m"] for r in good if r["min_clearance_m"] is not None]
            table.append(
                {
                    "family": family,
                    "mode": mode,
                    "solvable": f"{len(good)} of {len(mine)}",
                    "reached": f"{sum(r['outcome'] == 'reached' for r in good)} of {len(good)}",
                    "unreachable said": f"{sum(r['outcome'] == 'unreachable' for r in bad)} of {len(bad)}",
                    "stalled": sum(r["outcome"] == "stalled" for r in mine),
                    "collisions": sum(r["outcome"] == "collision" for r in mine),
                    "median time s": round(times[len(times) // 2], 2) if times else None,
                    "min clearance m": round(min(clearances), 3) if clearances else None,
                }
            )
    return table


def failures(rows: list[dict]) -> list[dict]:
    """Every world with a wrong outcome in some mode (a solvable one not reached, an unsolvable one
    not ``unreachable``), one row each with its outcome per mode; its name carries its family,
    variant and seed."""

    def wrong(r: dict) -> bool:
        return r["outcome"] != ("reached" if r["solvable"] else "unreachable")

    out: dict[str, dict] = {}
    for r in rows:
        if any(wrong(other) for other in rows if other["world"] == r["world"]):
            row = out.setdefault(r["world"], {"world": r["world"], "solvable": r["solvable"]})
            row[r["mode"]] = r["outcome"]
    return list(out.values())


def worlds(quick: bool, jobs: int | None = None) -> dict:
    """The worlds section: every generated world in every mode, ``jobs`` processes at a time."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    specs = list(world_specs(SEEDS_QUICK if quick else SEEDS_FULL))
    tasks = [(spec, mode) for spec in specs for mode in MODES]
    with ProcessPoolExecutor(max_workers=jobs or os.cpu_count() or 1) as pool:
        rows = list(pool.map(run_world, tasks, chunksize=4))
    return {"worlds": len(specs), "rows": rows, "table": world_table(rows), "failures": failures(rows)}
