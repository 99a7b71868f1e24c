"""The crowds section: every crowd scenario of the suite (and ``next/crowd_crossing6``) from the scan and
layered, with the planner tracking the movers from its scan, beside the same runs with the planner told
the movers' true positions and velocities (:class:`ToldMovers`): what perfect tracking would give.

Each scenario runs with several lidar noise seeds (the only randomness of a lockstep run), so one
lucky or unlucky run does not stand for the scenario.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import msgspec
import numpy as np

from apfnav.common.scenario import Scenario, crowd_scenario_names, load_scenario
from apfnav.common.tracking import MoverTracks, Returns, Track, TrackerConfig
from apfnav.common.world import MoverPaths

MODES = ("scan", "layered")
#: Lidar noise seeds per scenario and mode: five for the full bench, one for --quick.
SEEDS_FULL, SEEDS_QUICK = (1, 2, 3, 4, 5), (1,)
#: Velocities told are the movers' over this much sim time (the sim's step).
TOLD_STEP_S = 0.02


class ToldMovers(MoverTracks):
    """The tracks replaced by the truth: at every scan, each mover within the tracking range where it is,
    how fast it goes and how big it is (no occlusion, no lag, no noise)."""

    def __init__(self, paths: MoverPaths, config: TrackerConfig) -> None:
        super().__init__(config)
        self.paths = paths

    def observe(self, stamp: float, returns: Returns) -> None:
        paths = self.paths
        mx, my = paths.positions(stamp)
        ax, ay = paths.positions(stamp + TOLD_STEP_S)
        vx, vy = (ax - mx) / TOLD_STEP_S, (ay - my) / TOLD_STEP_S
        near = np.hypot(mx - returns.sensor[0], my - returns.sensor[1]) <= self.config.range_m + paths.radii
        rows = np.column_stack([mx, my, vx, vy, paths.radii, np.full(len(mx), stamp)])[near]
        self.rows = rows
        self._stamp = stamp
        self._untaken = [
            Track(int(i), row[:4].copy(), np.zeros((4, 4)), stamp, radius=float(row[4]))
            for i, row in zip(np.flatnonzero(near), rows, strict=True)
        ]


def crowd_scenarios() -> list[Scenario]:
    """apfnav's crowd scenarios and ``next/crowd_crossing6``."""
    return [load_scenario(name) for name in [*crowd_scenario_names(), "next/crowd_crossing6"]]


def run_crowd(task: tuple[Scenario, str, int, bool]) -> dict:
    """One crowd run, the default profile, the in-process lockstep loop: its row."""
    from apfnav.services.graph import GraphSettings, RobotLoop, run_in_process

    scenario, mode, seed, told = task
    scenario = msgspec.structs.replace(scenario, lidar=msgspec.structs.replace(scenario.lidar, seed=seed))

    def tell(_: str, loop: RobotLoop) -> None:
        planner = loop.planner
        if planner.movers is not None:
            planner.movers = ToldMovers(MoverPaths.of(scenario), planner.movers.config)

    summary = run_in_process(scenario, GraphSettings(obstacles=mode), prepare=tell if told else None)
    return {
        "scenario": scenario.name,
        "movers": len(scenario.movers),
        "mode": mode,
        "seed": seed,
        "told": told,
        "outcome": summary.outcome,
        "time_s": summary.time_to_goal_s,
        "collisions": summary.collisions,
        "struck": summary.struck,
        "min_clearance_m": summary.min_clearance_m,
    }


def _median(values: list[float]) -> float | None:
    values = sorted(values)
    return round(values[len(values) // 2], 2) if values else None


def crowd_table(rows: list[dict]) -> list[dict]:
    """By scenario and mode: runs reached, collisions, struck, median time and the least clearance, tracked
    and told."""
    table = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for mode in MODES:
            line: dict = {"scenario": name, "mode": mode}
            for told, label in ((False, "tracked"), (True, "told")):
                mine = [r for r in rows if r["scenario"] == name and r["mode"] == mode and r["told"] == told]
                if not mine:
                    continue
                line["movers"] = mine[0]["movers"]
                clearances = [r["min_clearance_m"] for r in mine if r["min_clearance_m"] is not None]
                line[f"{label} reached"] = f"{sum(r['outcome'] == 'reached' for r in mine)} of {len(mine)}"
                line[f"{label} collisions"] = sum(r["collisions"] for r in mine)
                line[f"{label} struck"] = sum(r["struck"] for r in mine)
                line[f"{label} median time s"] = _median([r["time_s"] for r in mine if r["time_s"] is not None])
                line[f"{label} min clearance m"] = round(min(clearances), 3) if clearances else None
            table.append(line)
    return table


def crowds(quick: bool, jobs: int | None = None) -> dict:
    """The crowds section, ``jobs`` processes at a time."""
    seeds = SEEDS_QUICK if quick else SEEDS_FULL
    tasks = [
        (s, mode, seed, told) for s in crowd_scenarios() for mode in MODES for seed in seeds for told in (False, True)
    ]
    with ProcessPoolExecutor(max_workers=jobs or os.cpu_count() or 1) as pool:
        rows = list(pool.map(run_crowd, tasks))
    return {"rows": rows, "table": crowd_table(rows)}
