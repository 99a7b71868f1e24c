"""``apfnav bench``: performance and navigation quality, measured side by side in one run.

Shared machines are noisy, so every number that matters comes with its
reference measured in the same run (the bare-Zenoh loop beside the real
graph, the ping-pong floor beside both) and is reported as a ratio and as
percentiles, never as a single absolute pass/fail time.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from apfnav.common.codec import STATUS, Codec, InvalidMessageError, encode
from apfnav.common.messages import (
    DesiredPose,
    Goal,
    ObstacleMap,
    Odometry,
    RunSummary,
    Status,
    Twist,
    Workspace,
    summary_from_json,
)
from apfnav.common.obstacles import Obstacles
from apfnav.common.processes import ManagedProcess, ProcessGroup, apfnav_argv
from apfnav.common.scenario import ScenarioError, bundled_scenario_dir, load_scenario, load_world
from apfnav.common.service import LOG_LEVEL_ENV
from apfnav.common.settings import PROFILES
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from apfnav.services.apf.core import ApfPlanner
from apfnav.services.graph import GraphSettings, run_in_process
from apfnav.tools.bench.core import (
    latency_block,
    median_call_us,
    navigation_row,
    navigation_totals,
    ratio,
    render_report,
)
from apfnav.tools.bench.cores import big_worlds, startup
from apfnav.tools.bench.crowds import crowds
from apfnav.tools.bench.fleet_bench import CpuSampler, fleets
from apfnav.tools.bench.routes import routes
from apfnav.tools.bench.sensing import sensing
from apfnav.tools.bench.soak import soak
from apfnav.tools.bench.worlds import worlds
from apfnav.tools.launch import member_argv, start_graph, start_router

SECTIONS = (
    "transport",
    "control_loop",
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
    "worlds",
    "crowds",
    "soak",
)
#: Sections run only when named (``--only worlds``: 900 runs; ``--only crowds``: 100; ``--only soak``: 40
#: minutes of real time).
NAMED_ONLY = ("worlds", "crowds", "soak")
#: Sections whose code lives in their own modules, as functions of the bench (its ``quick`` and ``env``).
ELSEWHERE: dict[str, Callable[[Bench], object]] = {
    "worlds": lambda bench: worlds(bench.quick),
    "crowds": lambda bench: crowds(bench.quick),
    "soak": lambda bench: soak(bench.quick, bench.env),
    "big_worlds": lambda bench: big_worlds(bench.quick),
    "startup": lambda bench: startup(bench.env, bench.quick),
    "sensing": lambda bench: sensing(bench.quick),
    "routes": lambda bench: routes(bench.quick),
    "fleets": lambda bench: fleets(bench.env, bench.quick),
}
#: Run unless --only says otherwise: all but those.
DEFAULT_SECTIONS = tuple(name for name in SECTIONS if name not in NAMED_ONLY)
APF_SIZES = (1, 10, 100, 1_000, 10_000, 100_000)
APF_TARGETS_US = {1: 20, 10: 20, 100: 20, 1_000: 20, 10_000: 100, 100_000: 1000}
NODES = [sys.executable, "-m", "apfnav.tools.bench.nodes"]


#: ``--json`` given without a path: the results go to stdout.
STDOUT = "-"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="a short run (under 2 minutes)")
    parser.add_argument(
        "--only",
        action="append",
        choices=SECTIONS,
        help="run only these sections (repeatable; worlds, crowds and soak run only when named)",
    )
    parser.add_argument("--suite", type=Path, help="scenario folder for navigation quality (default: shipped suite)")
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write all results as JSON here")
    parser.add_argument(
        "--json",
        nargs="?",
        const=STDOUT,
        metavar="",
        help="print all results as JSON on stdout instead of the tables (nothing else there)",
    )


class Bench:
    def __init__(self, quick: bool) -> None:
        self.quick = quick
        self.env = dict(os.environ) | {LOG_LEVEL_ENV: "WARNING"}

    def _group(self) -> ProcessGroup:
        return ProcessGroup(env=self.env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)

    def _router(self, group: ProcessGroup) -> str:
        return start_router(group).endpoint

    def _node_result(
        self,
        group: ProcessGroup,
        name: str,
        argv: list[str],
        timeout_s: float,
        cpu: dict | None = None,
        others: dict[str, ManagedProcess] | None = None,
    ) -> dict:
        """Run a bench node to its end: its JSON line. ``cpu``: filled with the CPU share (% of a core, after
        start-up) of it and of ``others`` while it ran."""
        process = group.start(name, argv)
        sampler = None if cpu is None else CpuSampler({**(others or {}), name: process})
        out, _ = process.popen.communicate(timeout=timeout_s)
        if sampler is not None:
            cpu.update(sampler.shares())
        return json.loads(out.strip().splitlines()[-1])

    # 1 --------------------------------------------------------------------
    def transport(self) -> dict:
        count = 500 if self.quick else 3000
        results = {}
        for mode, label in (
            ("peer", "peers linked directly (gossip router)"),
            ("client", "clients through the router"),
        ):
            with self._group() as group:
                endpoint = self._router(group)
                group.start("pong", [*NODES, "pong", "--connect", endpoint, "--mode", mode])
                data = self._node_result(
                    group, "ping", [*NODES, "ping", "--connect", endpoint, "--mode", mode, "--count", str(count)], 120
                )
            results[label] = latency_block(data["one_way_s"])
        return results

    def _real_graph(
        self, *sim_args: str, timeout_s: float, composed: bool = False, cpu: dict | None = None
    ) -> tuple[RunSummary, dict]:
        """Router, planner, controller and sim on paper_obstacle (or ``composed``: all three in one process);
        the sim's run summary, and each service's handler times from its last status. ``cpu``: filled with
        each member's CPU share (separate processes)."""
        with self._group() as group, tempfile.TemporaryDirectory() as tmp:
            summary_path = Path(tmp) / "summary.json"
            endpoint = self._router(group)
            connection = ["--connect", endpoint]
            statuses: dict[str, Status] = {}
            options = ConnectionOptions(mode="client", connect=(endpoint,))
            with open_session(options) as session:
                session.declare_subscriber("robot/status/*", lambda sample: _keep_status(statuses, sample))
                if composed:
                    # composed runs lockstep only: the "--lockstep" of sim_args is its default
                    extra = [a for a in sim_args if a != "--lockstep"]
                    argv = member_argv("composed", "paper_obstacle", connection, GraphSettings(), *extra)
                    sim = group.start("sim", [*argv, "--summary", str(summary_path)])
                else:
                    sim_args = (*sim_args, "--summary", str(summary_path))
                    members = start_graph(group, "paper_obstacle", connection, sim_args=sim_args)
                    sim = members["sim"]
                sampler = CpuSampler(members) if cpu is not None and not composed else None
                sim.popen.wait(timeout=timeout_s)
                if sampler is not None:
                    cpu.update(sampler.shares())
                time.sleep(1.2)  # one more status from each service after the run, with its handler times
            return summary_from_json(summary_path.read_bytes()), handler_times(statuses)

    def _bare_loop(
        self,
        *source_args: str,
        timeout_s: float,
        fanout: bool = False,
        navigator: bool = False,
        cpu: dict | None = None,
    ) -> dict:
        """The bare-Zenoh loop of the same shape (two relays and a source); the source's samples.
        ``fanout``: the relays also take what their services take (the controller odometry, both the goals);
        ``navigator``: a lockstep step also waits for the navigator relay's goal, as apfnav's sim waits for
        its navigator's target (four hops, not three)."""
        extra = ["--fanout"] * fanout
        with self._group() as group:
            endpoint = self._router(group)
            relays = {
                stage: group.start(stage, [*NODES, stage, "--connect", endpoint, *extra])
                for stage in ("relay-planner", "relay-controller")
            }
            if navigator:
                group.start("relay-navigator", [*NODES, "relay-navigator", "--connect", endpoint])
                source_args = (*source_args, "--navigator")
            argv = [*NODES, "source", "--connect", endpoint, *source_args]
            return self._node_result(group, "source", argv, timeout_s, cpu, relays)

    # 2 + 6 ----------------------------------------------------------------
    def control_loop(self) -> tuple[dict, dict]:
        sim_seconds = 6.0 if self.quick else 25.0
        steps = int(sim_seconds * 50)
        timeout = sim_seconds * 4 + 60
        graph_cpu: dict = {}
        bare_cpu: dict = {}
        limit = ("--time-limit-s", str(sim_seconds))
        summary, handlers = self._real_graph("--speed", "1", *limit, timeout_s=timeout, cpu=graph_cpu)
        plain = latency_block(self._bare_loop("--count", str(steps), timeout_s=timeout)["latency_s"])
        bare = self._bare_loop("--count", str(steps), timeout_s=timeout, fanout=True, cpu=bare_cpu)
        lat = summary.loop_latency_us
        apfnav = {"p50_us": lat and lat.p50, "p99_us": lat and lat.p99, "max_us": lat and lat.max, "n": summary.steps}
        bare_block = latency_block(bare["latency_s"])
        dora = self.dora(steps, lockstep=False)
        dora_block = latency_block(dora["latency_s"]) if dora else None
        loop = {
            "apfnav": apfnav,
            "bare": bare_block,
            "bare_plain": plain,
            "handlers": handlers,
            "dora": dora_block,
            "p50_vs_dora": ratio(apfnav["p50_us"], dora_block and dora_block["p50_us"]),
            "p50_ratio": ratio(apfnav["p50_us"], bare_block and bare_block["p50_us"]),
            "p99_ratio": ratio(apfnav["p99_us"], bare_block and bare_block["p99_us"]),
            "cpu": cpu_block(graph_cpu, bare_cpu),
        }
        late = summary.pacing_lateness_us
        pacing = {
            "lateness_p50_us": late and late.p50,
            "lateness_p99_us": late and late.p99,
            "lateness_max_us": late and late.max,
            "overruns": summary.overruns,
            "steps": summary.steps,
        }
        return loop, pacing

    # dora-rs ---------------------------------------------------------------
    def dora(self, steps: int, lockstep: bool) -> dict | None:
        """The same loop as a dora-rs dataflow, when dora-rs and its CLI are installed (else None)."""
        cli = Path(sys.executable).with_name("dora")
        try:
            import dora  # noqa: F401 - only probing that the optional package is there
        except ImportError:
            return None
        if not cli.exists():
            return None
        from apfnav.tools.bench.dora_loop import WARM_UP_STEPS, dataflow_yaml

        with tempfile.TemporaryDirectory(prefix="apfnav-dora-") as tmp:
            flow = Path(tmp) / "dataflow.yml"
            flow.write_text(dataflow_yaml(steps + WARM_UP_STEPS, lockstep))
            out = Path(tmp) / "result.json"
            subprocess.run(
                [str(cli), "run", str(flow)],
                cwd=tmp,
                env=self.env | {"APFNAV_DORA_OUT": str(out)},
                capture_output=True,
                timeout=steps * 0.02 * 4 + 120,
            )
            return json.loads(out.read_text()) if out.exists() else None

    # 3 --------------------------------------------------------------------
    def lockstep(self) -> dict:
        steps = 1000 if self.quick else 3000
        summary, handlers = self._real_graph("--lockstep", timeout_s=120)
        composed, _ = self._real_graph("--lockstep", timeout_s=120, composed=True)
        plain = self._bare_loop("--lockstep", "--count", str(steps), timeout_s=120)
        bare = self._bare_loop("--lockstep", "--count", str(steps), timeout_s=120, fanout=True)
        shaped = self._bare_loop("--lockstep", "--count", str(steps), timeout_s=120, fanout=True, navigator=True)
        in_process = run_in_process(load_scenario("paper_obstacle"))
        dora = self.dora(steps, lockstep=True)
        return {
            "apfnav_steps_per_s": summary.steps_per_s,
            "composed_steps_per_s": composed.steps_per_s,
            "composed_ratio": ratio(composed.steps_per_s, summary.steps_per_s),
            "handlers": handlers,
            "bare_plain_steps_per_s": round(plain["steps_per_s"], 1),
            "bare_steps_per_s": round(bare["steps_per_s"], 1),
            "bare_navigator_steps_per_s": round(shaped["steps_per_s"], 1),
            "ratio_vs_navigator_loop": ratio(summary.steps_per_s, shaped["steps_per_s"]),
            "dora_steps_per_s": round(dora["steps_per_s"], 1) if dora else None,
            "ratio_vs_dora": ratio(summary.steps_per_s, dora and dora["steps_per_s"]),
            "in_process_steps_per_s": in_process.steps_per_s,
            "ratio": ratio(summary.steps_per_s, bare["steps_per_s"]),
            "composed_vs_in_process": ratio(composed.steps_per_s, in_process.steps_per_s),
        }

    # 3b -------------------------------------------------------------------
    def sweep(self) -> dict:
        """Episodes per minute of ``apfnav sweep`` over the suite (a 3 x 2 gain grid), --jobs 1 and 2."""
        grid = ["--set", "apf.k_rep=0.1,0.2,0.4", "--set", "lyapunov.k1=20,40"]
        scenarios = ["paper_obstacle", "narrow_gap"] if self.quick else []
        rows = []
        for jobs in (1, 2):
            started = time.perf_counter()
            done = subprocess.run(
                apfnav_argv("sweep", *scenarios, *grid, "--jobs", str(jobs)),
                env=self.env,
                capture_output=True,
                text=True,
                timeout=1800,
            )
            wall = time.perf_counter() - started
            episodes = len(done.stdout.strip().splitlines()) - 1
            rows.append(
                {
                    "jobs": jobs,
                    "episodes": episodes,
                    "wall_s": round(wall, 1),
                    "per_min": round(episodes / wall * 60, 1),
                }
            )
        return {"grid": " ".join(grid), "rows": rows, "speedup_2_jobs": ratio(rows[0]["wall_s"], rows[1]["wall_s"])}

    # 4 --------------------------------------------------------------------
    def apf(self) -> list[dict]:
        rng = np.random.default_rng(0)
        rows = []
        for n in APF_SIZES:
            side = max(10.0, float(np.sqrt(n)) * 2.0)  # constant density: a few circles within q*
            planner = ApfPlanner()
            circles = (rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(0.05, 0.3, n))
            planner.set_obstacles(Obstacles.of_circles(*circles, planner.config.robot_radius_m))
            planner.set_goal(Goal(x=side * 0.9, y=side * 0.9))
            x, y = side / 2, side / 2
            us = median_call_us(lambda p=planner, x=x, y=y: p.forces(x, y), min_time_s=0.1 if self.quick else 0.5)
            rows.append(
                {"obstacles": n, "median_us": us, "target_us": APF_TARGETS_US[n], "met": us <= APF_TARGETS_US[n]}
            )
        return rows

    # 5 --------------------------------------------------------------------
    def codec(self) -> list[dict]:
        samples = [
            Odometry(stamp=1.0, x=1.0, y=2.0, theta=0.3, v=0.2, omega=0.1),
            DesiredPose(stamp=1.0, x=1.0, y=2.0, theta=0.3, f_x=1.0, f_y=2.0),
            Twist(stamp=1.0, v=0.2, omega=0.1, d=0.01, alpha=0.1, psi=0.2, lyapunov_v=0.3),
            Goal(x=4.0, y=4.5),
            ObstacleMap(workspace=Workspace(0.0, 5.5, 0.0, 5.0), xs=[2.5] * 25, ys=[2.75] * 25, radii=[0.5] * 25),
            Status(service="apf", state="running", received=100, published=99),
        ]
        rows = []
        for message in samples:
            codec = Codec(type(message))
            us = median_call_us(lambda c=codec, m=message: c.decode(encode(m)), min_time_s=0.05 if self.quick else 0.3)
            rows.append({"message": type(message).__name__, "bytes": len(encode(message)), "encode_decode_us": us})
        return rows

    # 7 --------------------------------------------------------------------
    def navigation(self, suite: Path) -> dict:
        """Every scenario in every obstacle mode it supports, both profiles; lockstep, and real time x4 unless quick."""
        clocks = [("lockstep", ["--lockstep"])] + ([] if self.quick else [("realtime x4", ["--speed", "4"])])
        rows = []
        for path in sorted(suite.glob("*.toml")) + sorted(suite.glob("*.json")):
            scenario = load_world(path)
            if not scenario.solo:
                continue  # the fleets section runs these
            modes = scenario.expected.modes if scenario.expected else ("map",)
            for (clock, clock_args), mode, profile in itertools.product(clocks, modes, PROFILES):
                argv = ["run", str(path), *clock_args, "--obstacles", mode, "--profile", profile, "--json", "--quiet"]
                done = subprocess.run(
                    apfnav_argv(*argv),
                    env=self.env,
                    capture_output=True,
                    text=True,
                    timeout=scenario.time_limit_s + 120,
                )
                row = navigation_row(scenario, summary_from_json(done.stdout.strip().splitlines()[-1]), profile)
                rows.append(
                    {"scenario": row.pop("scenario"), "profile": profile, "obstacles": mode, "clock": clock, **row}
                )
        return {"suite": str(suite), "rows": rows, "totals": navigation_totals(rows)}


def cpu_block(graph: dict, bare: dict) -> dict:
    """CPU shares at 50 Hz (% of one core after start-up): apfnav's members, the bare loop's processes, and
    sim + planner + controller against the bare loop's three (issue 24: at most 2x)."""
    three = [graph.get(name) for name in ("sim", "apf", "lyapunov")]
    relays = [bare.get(name) for name in ("source", "relay-planner", "relay-controller")]
    known = all(v is not None for v in three + relays)
    return {
        "apfnav_%": graph,
        "bare_%": bare,
        "ratio": ratio(sum(three), sum(relays)) if known else None,  # type: ignore[arg-type]
    }


def handler_times(statuses: dict[str, Status]) -> dict:
    """Handler p50/p99 (µs) per graph member, from its status."""
    return {
        service: {"p50_us": s.handler_us.p50, "p99_us": s.handler_us.p99} if s.handler_us else None
        for service, s in sorted(statuses.items())
        if service in ("sim", "apf", "lyapunov")
    }


def _keep_status(statuses: dict[str, Status], sample: object) -> None:
    try:
        status = STATUS.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
    except InvalidMessageError:
        return
    statuses[status.service] = status


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, {platform.system()} {platform.release()}"
    )


def main(args: argparse.Namespace) -> int:
    if args.json not in (None, STDOUT):  # the former --json PATH
        print(f"apfnav bench: --json {args.json} is now --summary {args.json}", file=sys.stderr)
        args.summary, args.json = Path(args.json), None
    suite = args.suite or bundled_scenario_dir()
    if not suite.is_dir():
        print(f"apfnav bench: --suite {suite} is not a folder", file=sys.stderr)
        return 2
    try:
        for path in suite.glob("*.toml"):
            load_world(path)
    except ScenarioError as exc:
        print(f"apfnav bench: {exc}", file=sys.stderr)
        return 2
    wanted = args.only or list(DEFAULT_SECTIONS)
    bench = Bench(args.quick)
    started = time.perf_counter()
    sections: dict[str, object] = {}
    for name in SECTIONS:
        if name not in wanted:
            continue
        print(f"apfnav bench: {name} ...", file=sys.stderr, flush=True)
        if name == "control_loop":
            sections["control_loop"], sections["pacing"] = bench.control_loop()
        elif name == "navigation":
            sections["navigation"] = bench.navigation(suite)
        elif name in ELSEWHERE:
            sections[name] = ELSEWHERE[name](bench)
        else:
            sections[name] = getattr(bench, name)()
    if "transport" in sections and "control_loop" in sections:
        floor = sections["transport"]["peers linked directly (gossip router)"]  # type: ignore[index]
        sections["control_loop"]["p50_vs_pingpong"] = ratio(  # type: ignore[index]
            sections["control_loop"]["apfnav"]["p50_us"],
            floor and floor["p50_us"],  # type: ignore[index]
        )
    results = {
        "mode": "quick" if args.quick else "full",
        "machine": machine_description(),
        "elapsed_s": round(time.perf_counter() - started, 1),
        "sections": sections,
    }
    text = json.dumps(results, indent=2) + "\n"
    if args.json == STDOUT:
        sys.stdout.write(text)
    else:
        print(render_report(results))
        print(f"\n_total {results['elapsed_s']} s_")
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(text)
    return 0
