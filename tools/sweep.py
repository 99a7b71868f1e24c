"""``apfnav sweep [SCENARIO...] --set k_rep=0.1,0.2 --set k1=20,40 [--profile P] [--jobs N] [--csv PATH]``.

Runs every cell of the grid (each combination of the ``--set`` values, on each scenario; no
scenario: the shipped suite) as a composed lockstep graph (:mod:`apfnav.services.composed`), one
graph per job at a time, each job a process with its own Zenoh session (isolated: no router, no
scouting) and each cell on its own namespace ``sweep/<cell>``. Prints a table of outcome, time to
goal, path ratio (path length / straight line, reached runs only) and minimum clearance per cell
(``--json``: the rows as JSON), a line on stderr as each cell finishes; ``--csv`` writes the table.

``--set FIELD=V1,V2,...``: FIELD is a planner, controller or sim setting as its flag names it
(``--q-star-m``: ``q_star_m``, or ``q-star-m``); ``apf.FIELD``, ``lyapunov.FIELD`` or ``sim.FIELD``
picks one section where two share a field (``profile``; ``--profile`` sets both). Every name and
value is checked before anything runs (exit 2 on a bad one).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import msgspec

from apfnav.common.keys import Keys
from apfnav.common.messages import RunSummary
from apfnav.common.scenario import Scenario, ScenarioError, bundled_scenario_names, load_scenario
from apfnav.common.settings import add_obstacle_arguments, add_profile_argument, as_field_name, field_named
from apfnav.services.graph import GraphSettings
from apfnav.services.sim.world import WorldSim
from apfnav.tools.progress import aligned
from apfnav.tools.run import error_summary

#: ``--set`` sections → the GraphSettings field they name.
SECTIONS = {"apf": "planner", "lyapunov": "controller", "sim": "sim"}


@dataclass(frozen=True)
class Axis:
    """One ``--set``: a settings field (of one section, or of each that has it) and the values it takes."""

    name: str  # the column: the field, or SECTION.FIELD as given (k_rep, apf.k_rep)
    sections: tuple[str, ...]  # GraphSettings fields
    field: str
    values: tuple[object, ...]


def _struct(section: str) -> type[msgspec.Struct]:
    return type(getattr(GraphSettings(), SECTIONS[section]))


def parse_set(text: str) -> Axis:
    """``[SECTION.]FIELD=V1,V2``: FIELD as its flag names it (``q_star_m``, ``q-star-m``, ``--q-star-m``, or
    a former spelling); without SECTION, every section that has the field (``profile``: planner and
    controller). ValueError naming what is wrong."""
    name, sep, values_text = text.partition("=")
    section, _, written = name.strip().rpartition(".")
    if not sep or not written:
        raise ValueError(f"--set {text!r}: write FIELD=V1,V2,... (e.g. k_rep=0.1,0.2 or apf.k_rep=0.1,0.2)")
    if section and section not in SECTIONS:
        raise ValueError(f"--set {text!r}: section {section!r} is not one of {', '.join(SECTIONS)}")
    searched = [section] if section else list(SECTIONS)
    found = {s: f for s in searched if (f := field_named(_struct(s), written))}
    if not found:
        where = section or " or ".join(SECTIONS)
        known = sorted({f.name for s in searched for f in msgspec.structs.fields(_struct(s))})
        raise ValueError(f"--set {text!r}: {where} has no field {written!r}; there are {', '.join(known)}")
    field = next(iter(found.values()))
    if not values_text.strip():
        raise ValueError(f"--set {text!r}: no values")
    sections = tuple(SECTIONS[s] for s in found)
    defaults = getattr(GraphSettings(), sections[0])  # a field two sections share has one type (profile)
    values = tuple(_value(text, field, raw.strip(), defaults) for raw in values_text.split(","))
    if as_field_name(written) != field:  # a former spelling: taken, with a note
        print(f"apfnav sweep: --set {written} is now {field}", file=sys.stderr)
    return Axis(f"{section}.{field}" if section else field, sections, field, values)


def _value(text: str, field: str, raw: str, defaults: msgspec.Struct) -> object:
    """One value, converted to the field's type by msgspec and checked (finite, not negative)."""
    try:
        value = None if raw.lower() == "none" else msgspec.json.decode(raw.encode())  # none: as the flag takes it
    except msgspec.DecodeError:
        value = raw  # a plain word: a string field (e.g. lyapunov.planner=apf)
    if isinstance(getattr(defaults, field), str):
        value = raw  # a string field takes the text as written, digits too
    try:
        replaced = msgspec.structs.replace(defaults, **{field: value})
        checked = msgspec.convert(msgspec.to_builtins(replaced), type(defaults))
    except (msgspec.ValidationError, TypeError) as exc:
        raise ValueError(f"--set {text!r}: {field}={raw!r}: {exc}") from None
    result = getattr(checked, field)
    if isinstance(result, float) and not (math.isfinite(result) and result >= 0.0):
        raise ValueError(f"--set {text!r}: {field}={raw!r} must be a finite number >= 0")
    return result


def cells(
    scenarios: list[str], axes: list[Axis], base: GraphSettings
) -> list[tuple[str, dict[str, object], GraphSettings]]:
    """(scenario, {axis name: value}, settings) for every combination, scenarios outermost."""
    out = []
    for scenario in scenarios:
        for combination in itertools.product(*(axis.values for axis in axes)) if axes else [()]:
            settings = base
            for axis, value in zip(axes, combination, strict=True):
                for name in axis.sections:
                    section = msgspec.structs.replace(getattr(settings, name), **{axis.field: value})
                    settings = msgspec.structs.replace(settings, **{name: section})
            out.append((scenario, {a.name: v for a, v in zip(axes, combination, strict=True)}, settings))
    return out


def run_cell(scenario: str, settings_json: bytes, namespace: str) -> bytes:
    """One composed lockstep run on a fresh isolated session; its summary as JSON (runs in a job process)."""
    os.environ.setdefault("APFNAV_LOG", "WARNING")
    from apfnav.common.service import ServiceShell
    from apfnav.common.zenoh_session import ConnectionOptions
    from apfnav.services.composed import ComposedGraph

    settings = msgspec.json.decode(settings_json, type=GraphSettings)
    with ServiceShell.connect("composed", ConnectionOptions(namespace=namespace), Keys(namespace)) as shell:
        summary = ComposedGraph(shell, load_scenario(scenario), settings).run()
    return msgspec.json.encode(summary)


def check_buildable(scenario: Scenario, settings: GraphSettings) -> None:
    """Build the three cores of a cell (raises what a core raises for settings it refuses)."""
    WorldSim(scenario, settings.sim)
    settings.planner.planner(scenario.robot_radius, scenario.goal_tolerance_m)
    settings.controller.controller(scenario.robot_radius)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenarios", nargs="*", metavar="SCENARIO", help="scenario files or names (default: the suite)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=V1,V2",
        help="a grid axis: a flag's field (k_rep, q_star_m, k1, rate_hz...; apf.FIELD, lyapunov.FIELD or sim.FIELD "
        "for one section) and its values; repeatable",
    )
    add_profile_argument(parser)
    add_obstacle_arguments(parser)
    parser.add_argument("--jobs", type=int, default=1, help="parallel jobs (default 1)")
    parser.add_argument("--csv", type=Path, metavar="PATH", help="write the table as CSV here")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON on stdout instead of the table")


def plural(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def main(args: argparse.Namespace) -> int:
    try:
        axes = [parse_set(text) for text in args.set]
        scenarios = args.scenarios or bundled_scenario_names()
        for scenario in scenarios:
            load_scenario(scenario)
        if not 1 <= args.jobs <= 64:
            raise ValueError(f"--jobs {args.jobs}: give 1..64")
    except (ValueError, ScenarioError) as exc:
        print(f"apfnav sweep: {exc}", file=sys.stderr)
        return 2
    grid = cells(scenarios, axes, GraphSettings.of_profile(args.profile, args.obstacles))
    try:
        for scenario, _, settings in grid:  # every cell's cores can be built: nothing fails half-way
            check_buildable(load_scenario(scenario), settings)
    except Exception as exc:  # a value the field's type allows but the core refuses
        print(f"apfnav sweep: these settings cannot run: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    results = run_grid(grid, args.jobs)
    wall_s = time.perf_counter() - started
    rows = table_rows(grid, results, [a.name for a in axes])
    if args.json:
        sys.stdout.write(msgspec.json.encode(rows).decode() + "\n")
    else:
        print_table(rows)
    print(
        f"apfnav sweep: {plural(len(grid), 'episode')} in {wall_s:.1f} s with --jobs {args.jobs} "
        f"({len(grid) / wall_s * 60:.0f} episodes/min)",
        file=sys.stderr,
    )
    if args.csv is not None:
        with args.csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return 0


def cell_line(done: int, total: int, scenario: str, values: dict[str, object], summary: RunSummary) -> str:
    """The progress line of a finished cell (stderr): which, and how it ended."""
    cell = " ".join([Path(scenario).stem, *(f"{k}={v}" for k, v in values.items())])
    reached = summary.time_to_goal_s
    how = f"in {reached:.2f} s" if reached is not None else f"at {summary.sim_time_s:.2f} s (sim)"
    return f"apfnav sweep: [{done}/{total}] {cell}: {summary.outcome} {how}"


def run_grid(grid: list, jobs: int) -> list[RunSummary]:
    """Every cell's summary, in grid order; a line on stderr as each cell finishes."""
    results: list[RunSummary | None] = [None] * len(grid)
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = {
            pool.submit(run_cell, scenario, msgspec.json.encode(settings), f"sweep/c{i}"): i
            for i, (scenario, _, settings) in enumerate(grid)
        }
        for done, future in enumerate(as_completed(futures), 1):
            index = futures[future]
            try:
                summary = msgspec.json.decode(future.result(), type=RunSummary)
            except Exception as exc:  # one cell's failure is that cell's outcome, not the sweep's end
                summary = error_summary(load_scenario(grid[index][0]), f"{type(exc).__name__}: {exc}", 0.0, None)
            results[index] = summary
            print(cell_line(done, len(grid), grid[index][0], grid[index][1], summary), file=sys.stderr, flush=True)
    return [r for r in results if r is not None]


def table_rows(grid: list, results: list[RunSummary], axis_names: list[str]) -> list[dict[str, object]]:
    """One row per cell: its scenario and axis values, and the summary's outcome and figures (None where the
    summary has none: a path ratio only for a reached goal)."""
    rows = []
    for (scenario, values, _), summary in zip(grid, results, strict=True):
        row: dict[str, object] = {"scenario": Path(scenario).stem, **{n: values[n] for n in axis_names}}
        row |= {
            "outcome": summary.outcome,
            "time_to_goal_s": summary.time_to_goal_s,
            "path_ratio": None if summary.path_ratio is None else round(summary.path_ratio, 3),
            "min_clearance_m": None if summary.min_clearance_m is None else round(summary.min_clearance_m, 4),
        }
        rows.append(row)
    return rows


def print_table(rows: list[dict[str, object]]) -> None:
    headers = list(rows[0])
    text = [[("—" if row[h] is None else str(row[h])) for h in headers] for row in rows]
    print("\n".join(aligned([headers, *text])))
