"""The bench's soak section (``--only soak``): long real-time runs, watched for memory and latency drift.

- **one robot** on ``mission_square`` looping its four waypoints (goal after goal) at 50 Hz in real time;
- **a fleet** of :func:`~apfnav.tools.bench.fleets.scale_fleet` robots at 50 Hz in real time, each
  shuttling along its own lane between its start and its goal (:func:`~apfnav.tools.bench.fleets.shuttling`).

Every process of the graph (router, sim, planner, controller, navigator) is sampled every few seconds for
its resident memory (``VmRSS``); a listener on the bus times each step from odometry k to command k
(one robot's keys; in a fleet, its first robot's), and the latencies are cut into windows. Reported: each
process's memory after the warm-up and at the end (growth, target ≤ 5 MB), each window's p99 (the last
window's within 1.2× of the first's), and the sim's overruns.
"""

from __future__ import annotations

import subprocess
import tempfile
import threading
import time
from pathlib import Path

from apfnav.common.codec import ODOMETRY, TWIST, Codec, InvalidMessageError
from apfnav.common.messages import summary_from_json
from apfnav.common.processes import ProcessGroup
from apfnav.common.scenario import bundled_scenario_dir
from apfnav.common.stats import percentiles_us
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from apfnav.tools.bench.fleets import fleet_toml, scale_fleet, shuttling
from apfnav.tools.launch import start_graph, start_router

RSS_GROWTH_TARGET_MB = 5.0
P99_DRIFT_TARGET = 1.2
FLEET_ROBOTS = 50
SAMPLE_S = 5.0


def rss_mb(pid: int) -> float | None:
    """A process's resident memory now, MB (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class StepListener:
    """Odometry k → command k as a listener on the bus sees them: (arrival of the command, latency) per step."""

    def __init__(self, odom_key: str, cmd_key: str, session: object) -> None:
        self._sent: dict[float, float] = {}
        self.samples: list[tuple[float, float]] = []
        self._lock = threading.Lock()
        session.declare_subscriber(odom_key, self._on_odom)  # type: ignore[attr-defined]
        session.declare_subscriber(cmd_key, self._on_cmd)  # type: ignore[attr-defined]

    def _on_odom(self, sample: object) -> None:
        now, stamp = time.perf_counter(), _stamp(ODOMETRY, sample)
        if stamp is None:
            return
        with self._lock:
            self._sent.setdefault(stamp, now)
            if len(self._sent) > 1000:
                self._sent.pop(next(iter(self._sent)))

    def _on_cmd(self, sample: object) -> None:
        now, stamp = time.perf_counter(), _stamp(TWIST, sample)
        if stamp is None:
            return
        with self._lock:
            sent = self._sent.pop(stamp, None)
            if sent is not None:
                self.samples.append((now, now - sent))


def _stamp(codec: Codec, sample: object) -> float | None:
    """The stamp of a sample's message (None: not one)."""
    try:
        return codec.decode(sample.payload.to_bytes()).stamp  # type: ignore[attr-defined]
    except InvalidMessageError:
        return None


def _soak_run(env: dict, scenario: str, keys: tuple[str, str], run_s: float, windows: int) -> dict:
    """One graph on a router of its own for ``run_s`` of sim time (real time): memory and latency over time."""
    group = ProcessGroup(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with group, tempfile.TemporaryDirectory(prefix="apfnav-soak-") as tmp:
        router = start_router(group)
        connection = ["--connect", router.endpoint]
        summary_path = Path(tmp) / "summary.json"
        with open_session(ConnectionOptions(mode="client", connect=(router.endpoint,))) as session:
            listener = StepListener(*keys, session)
            sim_args = ("--time-limit-s", str(run_s), "--summary", str(summary_path))
            members = {"router": group.get("router"), **start_graph(group, scenario, connection, sim_args=sim_args)}
            started = time.perf_counter()
            rss: dict[str, list[tuple[float, float]]] = {name: [] for name in members}
            while members["sim"].popen.poll() is None and time.perf_counter() - started < run_s * 2 + 120:
                now = time.perf_counter() - started
                for name, process in members.items():
                    value = rss_mb(process.pid)
                    if value is not None:
                        rss[name].append((now, value))
                try:
                    members["sim"].popen.wait(timeout=SAMPLE_S)
                except subprocess.TimeoutExpired:
                    pass
            members["sim"].popen.wait(timeout=60)
        summary = summary_from_json(summary_path.read_bytes())
    return {"summary": summary, "rss": rss, "latency": listener.samples, "started": started, "windows": windows}


def _report(label: str, run: dict, run_s: float) -> dict:
    """The figures of one soak run: memory per process (after the first window, at the end) and p99 per window."""
    window_s = run_s / run["windows"]
    warm = window_s  # the first window is the warm-up: imports, the first plans, the caches filling
    memory = []
    for name, samples in run["rss"].items():
        after = [mb for t, mb in samples if t >= warm]
        if not after:
            continue
        memory.append(
            {
                "run": label,
                "process": name,
                "rss_after_warm_up_mb": round(after[0], 1),
                "rss_end_mb": round(after[-1], 1),
                "rss_max_mb": round(max(after), 1),
                "growth_mb": round(after[-1] - after[0], 1),
                "met": after[-1] - after[0] <= RSS_GROWTH_TARGET_MB,
            }
        )
    start = run["latency"][0][0] if run["latency"] else 0.0
    windows = []
    for k in range(run["windows"]):
        lat = [s for t, s in run["latency"] if k * window_s <= t - start < (k + 1) * window_s]
        pct = percentiles_us(lat)
        windows.append(
            {
                "run": label,
                "window": f"{k * window_s / 60:g}-{(k + 1) * window_s / 60:g} min",
                "steps": len(lat),
                "p50_us": pct and pct.p50,
                "p99_us": pct and pct.p99,
                "max_us": pct and pct.max,
            }
        )
    first, last = windows[0]["p99_us"], windows[-1]["p99_us"]
    drift = round(last / first, 2) if first and last else None
    summary = run["summary"]
    return {
        "memory": memory,
        "windows": windows,
        "total": {
            "run": label,
            "sim_s": summary.sim_time_s,
            "steps": summary.steps,
            "overruns": summary.overruns,
            "outcome": summary.outcome,
            "p99_last_vs_first": drift,
            "p99_met": drift is not None and drift <= P99_DRIFT_TARGET,
            "rss_growth_max_mb": max((m["growth_mb"] for m in memory), default=None),
            "rss_met": all(m["met"] for m in memory),
        },
    }


def soak(quick: bool, env: dict | None = None) -> dict:
    """One robot for 30 minutes and a 50-robot fleet for 10 (quick: 2 and 1), windows of 5 minutes (quick: 30 s)."""
    env = env or {}
    one_s, fleet_s = (120.0, 60.0) if quick else (1800.0, 600.0)
    window_s = 30.0 if quick else 300.0
    with tempfile.TemporaryDirectory(prefix="apfnav-soak-worlds-") as folder:
        mission = Path(folder) / "mission_loop.toml"
        text = (bundled_scenario_dir() / "mission_square.toml").read_text()
        mission.write_text(text.replace("loops = 1\n", "loops = 1000\n"))  # the sim's time limit ends it
        fleet = Path(folder) / f"soak{FLEET_ROBOTS}.toml"
        # Each robot shuttles along its own lane, goal and back, until the time limit ends the run.
        fleet.write_text(fleet_toml(shuttling(scale_fleet(FLEET_ROBOTS, crossing=False), loops=1000)))
        runs = [
            ("one robot, mission loop", str(mission), ("robot/odom", "robot/cmd_vel"), one_s),
            (f"{FLEET_ROBOTS} robots", str(fleet), ("fleet/r1/odom", "fleet/r1/cmd_vel"), fleet_s),
        ]
        out: dict[str, list] = {"memory": [], "windows": [], "totals": []}
        for label, path, keys, run_s in runs:
            report = _report(label, _soak_run(env, path, keys, run_s, round(run_s / window_s)), run_s)
            out["memory"] += report["memory"]
            out["windows"] += report["windows"]
            out["totals"].append(report["total"])
    return out | {"sample_s": SAMPLE_S, "window_s": window_s}
