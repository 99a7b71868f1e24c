"""Benchmark arithmetic and reporting: pure functions over measured samples and summaries."""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

from apfnav.common.messages import RunSummary
from apfnav.common.scenario import Scenario
from apfnav.common.stats import percentiles_us

WAFFLE_PI_V_MAX_MPS = 0.26


def barn_score(
    success: bool, time_s: float | None, straight_line_m: float, v_max_mps: float = WAFFLE_PI_V_MAX_MPS
) -> float:
    """BARN-style score: success × T* / clip(T, 2T*, 8T*), T* = straight-line length / v_max."""
    if not success or time_s is None or straight_line_m <= 0:
        return 0.0
    t_star = straight_line_m / v_max_mps
    return t_star / min(max(time_s, 2.0 * t_star), 8.0 * t_star)


def navigation_row(scenario: Scenario, summary: RunSummary, profile: str = "smooth") -> dict:
    """One scenario's navigation-quality row from its run summary (a run of ``profile``)."""
    expected = scenario.expected.outcome_for(profile) if scenario.expected else "reached"
    reached = summary.outcome == "reached"
    return {
        "scenario": scenario.name,
        "outcome": summary.outcome,
        "as_expected": summary.outcome == expected,
        "time_to_goal_s": summary.time_to_goal_s,
        "path_length_m": round(summary.path_length_m, 3),
        # The summary's own ratio: over the goal's legs (a mission back to its start has no straight line).
        "path_ratio": round(summary.path_ratio, 3) if reached and summary.path_ratio is not None else None,
        "min_clearance_m": None if summary.min_clearance_m is None else round(summary.min_clearance_m, 3),
        "final_error_m": round(summary.final_position_error_m, 4),
        "dwell_s": summary.dwell_time_s,
        "mean_abs_accel_mps2": round(summary.mean_abs_accel_mps2, 4),
        "mean_abs_dω_dt": round(summary.mean_abs_angular_accel_rad_s2, 4),
        "stop_turns": summary.stop_turn_events,
        "barn_score": round(barn_score(reached, summary.time_to_goal_s, scenario.straight_line_m), 3),
        "collisions": summary.collisions,
        "stalls": summary.stalls,
    }


def navigation_totals(rows: list[dict]) -> dict:
    return {
        "scenarios": len(rows),
        "success_rate": round(sum(r["outcome"] == "reached" for r in rows) / len(rows), 3) if rows else 0.0,
        "as_expected": sum(r["as_expected"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "stalls": sum(r["stalls"] for r in rows),
        "mean_barn_score": round(statistics.fmean(r["barn_score"] for r in rows), 3) if rows else 0.0,
    }


def median_call_us(fn: Callable[[], object], min_time_s: float = 0.2, repeats: int = 7) -> float:
    """Median over ``repeats`` batches of the per-call time of ``fn``, µs (batches sized to ``min_time_s``)."""
    fn()
    calls = 1
    while True:
        started = time.perf_counter()
        for _ in range(calls):
            fn()
        if time.perf_counter() - started >= min_time_s / repeats or calls >= 1 << 20:
            break
        calls *= 2
    batches = []
    for _ in range(repeats):
        started = time.perf_counter()
        for _ in range(calls):
            fn()
        batches.append((time.perf_counter() - started) / calls)
    return round(statistics.median(batches) * 1e6, 3)


def latency_block(samples_s: list[float]) -> dict | None:
    pct = percentiles_us(samples_s)
    return None if pct is None else {"p50_us": pct.p50, "p99_us": pct.p99, "max_us": pct.max, "n": len(samples_s)}


def ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0 or not math.isfinite(a) or not math.isfinite(b):
        return None
    return round(a / b, 2)


def _fmt(value: object) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


def markdown_table(rows: list[dict], columns: list[str] | None = None) -> str:
    if not rows:
        return "_(no rows)_"
    columns = columns or list(dict.fromkeys(key for row in rows for key in row))
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines)


def _transport_section(data: dict) -> list[str]:
    return [
        "## 1. Transport floor (Zenoh ping-pong, one way = RTT/2)",
        "",
        markdown_table([{"arrangement": k, **v} for k, v in data.items()]),
        "",
    ]


def _control_loop_section(c: dict) -> list[str]:
    rows = [
        {"loop": "apfnav services", **(c["apfnav"] or {})},
        {"loop": "bare Zenoh loop, apfnav's fan-out (controller on odometry too)", **(c["bare"] or {})},
        {"loop": "bare Zenoh loop, plain", **(c.get("bare_plain") or {})},
        {"loop": "dora-rs dataflow, Python nodes", **(c.get("dora") or {"n": "not installed"})},
    ]
    return [
        "## 2. Control-loop latency at 50 Hz (odom k published → cmd_vel k received by the sim)",
        "",
        markdown_table(rows),
        "",
        f"ratios apfnav / bare (same fan-out): p50 {_fmt(c['p50_ratio'])} (target ≤ 1.2), "
        f"p99 {_fmt(c['p99_ratio'])} (target ≤ 1.5); apfnav p50 / ping-pong one-way p50: "
        f"{_fmt(c.get('p50_vs_pingpong'))}; apfnav p50 / dora-rs p50: {_fmt(c.get('p50_vs_dora'))}",
        "",
        *_cpu_lines(c.get("cpu")),
        *_handler_lines(c.get("handlers")),
    ]


def _cpu_lines(cpu: dict | None) -> list[str]:
    """CPU at 50 Hz, % of one core after start-up, apfnav's members beside the bare loop's processes."""
    if not cpu:
        return []
    shares = ", ".join(f"{name} {_fmt(v)}" for name, v in sorted(cpu["apfnav_%"].items()))
    bare = ", ".join(f"{name} {_fmt(v)}" for name, v in sorted(cpu["bare_%"].items()))
    return [
        f"CPU at 50 Hz (% of one core after start-up): apfnav {shares}; bare loop {bare}; sim + apf + lyapunov "
        f"/ the bare loop's three: {_fmt(cpu['ratio'])} (target ≤ 2)",
        "",
    ]


def _handler_lines(handlers: dict | None) -> list[str]:
    """Each service's handler time (sample arrival → answer put), from its status; target p50 ≤ 25 µs."""
    if not handlers:
        return []
    rows = [{"service": name, **(times or {"p50_us": None})} for name, times in handlers.items()]
    return ["handler time per service (arrival → answer put; target p50 ≤ 25 µs):", "", markdown_table(rows), ""]


def _lockstep_section(s: dict) -> list[str]:
    rows = [
        {"loop": "apfnav (paper_obstacle), separate processes", "steps_per_s": s["apfnav_steps_per_s"]},
        {
            "loop": "apfnav composed (one process, every message on the bus)",
            "steps_per_s": s.get("composed_steps_per_s"),
        },
        {"loop": "bare Zenoh loop, apfnav's fan-out", "steps_per_s": s["bare_steps_per_s"]},
        {
            "loop": "bare Zenoh loop, apfnav's fan-out and its navigator's hop (four hops a step)",
            "steps_per_s": s.get("bare_navigator_steps_per_s"),
        },
        {"loop": "bare Zenoh loop, plain", "steps_per_s": s.get("bare_plain_steps_per_s")},
        {"loop": "dora-rs dataflow, Python nodes", "steps_per_s": s.get("dora_steps_per_s") or "not installed"},
        {"loop": "cores in one process (no transport)", "steps_per_s": s["in_process_steps_per_s"]},
    ]
    return [
        "## 3. Lockstep throughput (steps/s)",
        "",
        markdown_table(rows),
        "",
        f"ratio apfnav / bare (same fan-out): {_fmt(s['ratio'])} (target ≥ 0.8); apfnav / bare with the "
        f"navigator's hop: {_fmt(s.get('ratio_vs_navigator_loop'))}; composed / separate: "
        f"{_fmt(s.get('composed_ratio'))} (target ≥ 5); composed / cores alone: "
        f"{_fmt(s.get('composed_vs_in_process'))} (target ≥ 0.7); apfnav / dora-rs: {_fmt(s.get('ratio_vs_dora'))}",
        "",
        *_handler_lines(s.get("handlers")),
    ]


def _sweep_section(s: dict) -> list[str]:
    return [
        f"## 3b. Sweep throughput (`apfnav sweep` {s['grid']}, composed lockstep)",
        "",
        markdown_table(s["rows"]),
        "",
        f"--jobs 2 / --jobs 1 speed-up: {_fmt(s['speedup_2_jobs'])}",
        "",
    ]


def _table_section(title: str) -> Callable[[object], list[str]]:
    return lambda data: [title, "", markdown_table(data if isinstance(data, list) else [data]), ""]


def _two_tables(title: Callable[[dict], str], first: str, between: str, second: str) -> Callable[[dict], list[str]]:
    """A section of two tables (the results' ``first`` and ``second``) with a line between them."""
    return lambda data: [
        *(title(data), "", markdown_table(data[first]), ""),
        *(between, "", markdown_table(data[second]), ""),
    ]


def _navigation_section(nav: dict) -> list[str]:
    title = f"## 7. Navigation quality ({nav['suite']}; every obstacle mode a scenario supports)"
    return [title, "", markdown_table(nav["rows"]), "", markdown_table([nav["totals"]]), ""]


#: Report sections in order: results key -> its renderer.
SECTION_RENDERERS: dict[str, Callable] = {
    "transport": _transport_section,
    "control_loop": _control_loop_section,
    "lockstep": _lockstep_section,
    "sweep": _sweep_section,
    "apf": _table_section("## 4. APF force evaluation (core only), median µs"),
    "sensing": lambda data: [
        "## 4b. Sensing: the LDS ray cast and the planner from a scan, median µs",
        "",
        markdown_table(data["raycast"]),
        "",
        markdown_table(data["planner_from_scan"]),
        "",
    ],
    "routes": _two_tables(
        lambda _: "## 4c. Routes: planning from an obstacle map (grid, distance transform, A*) at 0.05 m, ms",
        "planning",
        "The search alone on the same cost grid, by library:",
        "search",
    ),
    "big_worlds": _two_tables(
        lambda data: (
            f"## 4d. Big worlds: a step's planner and controller, in-process lockstep, {data['sim_s']:g} s "
            f"of sim time (the first {data['warm_up_s']:g} s, with the first route, left out), µs"
        ),
        "rows",
        "The big world against the paper's sphere (issue 24: within 1.5x):",
        "ratios",
    ),
    "startup": lambda data: [
        "## 4e. Start-up: `apfnav run --lockstep` (its own router) from the command to its first step (target ≤ 1.5 s)",
        "",
        markdown_table(data["rows"]),
        "",
    ],
    "codec": _table_section("## 5. Codec: encode + decode, µs"),
    "pacing": _table_section("## 6. Real-time pacing: sim step lateness against its deadlines, whole graph at 50 Hz"),
    "navigation": _navigation_section,
    "worlds": lambda data: [
        f"## 9. Worlds nobody tuned for: {data['worlds']} generated worlds x 3 modes, default profile, lockstep",
        "",
        markdown_table(data["table"]),
        "",
        f"Worlds with a wrong outcome ({len(data['failures'])}; the name is family-variant-seed):",
        "",
        markdown_table(data["failures"]) if data["failures"] else "none",
        "",
    ],
    "crowds": lambda data: [
        "## 10. Crowds: tracked movers from the scan beside the planner told the truth, default profile, lockstep",
        "",
        markdown_table(data["table"]),
        "",
    ],
    "soak": lambda data: [
        f"## 11. Soak: real time at 50 Hz, memory sampled every {data['sample_s']:g} s, latency in windows of "
        f"{data['window_s'] / 60:g} min",
        "",
        markdown_table(data["totals"]),
        "",
        "Resident memory per process (after the first window, and at the end; target: growth ≤ 5 MB):",
        "",
        markdown_table(data["memory"]),
        "",
        "Odometry k → command k as a listener on the bus sees it, per window (target: the last p99 within 1.2x "
        "of the first):",
        "",
        markdown_table(data["windows"]),
        "",
    ],
    "fleets": lambda data: [
        "## 8. Fleets: the fleet scenarios beside ORCA (holonomic discs; an anchor, not a like-for-like)",
        "",
        markdown_table(data["suite"]),
        "",
        f"Scale: one world at 50 Hz in real time for {data['scale']['run_s']:g} s, one controller, "
        "one planner (two shards from 100 robots); CPU is % of one core after start-up:",
        "",
        markdown_table(data["scale"]["realtime"]),
        "",
        "The same fleets in lockstep:",
        "",
        markdown_table(data["scale"]["lockstep"]),
        "",
    ],
}


def render_report(results: dict) -> str:
    """The whole benchmark as markdown, one table per section."""
    out = [f"# apfnav bench ({results['mode']})", "", f"machine: {results['machine']}", ""]
    for name, render in SECTION_RENDERERS.items():
        if name in results["sections"]:
            out += render(results["sections"][name])
    return "\n".join(out)
