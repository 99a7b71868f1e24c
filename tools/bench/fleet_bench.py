"""The bench's fleet section: the fleet scenarios beside ORCA, and how the loop scales with robots.

- **suite**: every fleet scenario of the suite (and the seeded 12-robot random one) run with
  ``apfnav run`` in lockstep and in real time x2, beside ORCA (:mod:`apfnav.tools.bench.orca`) on the
  same starts and goals: when the last robot arrived, the closest two bodies came, robot contacts.
- **scale**: :func:`~apfnav.tools.bench.fleets.scale_fleet` at 50 Hz in real time for a minute with
  one planner and one controller process (and with two planner shards from 100 robots): the sim's
  overruns, the loop latency (odometry out to its command in, every robot's), and the CPU each process
  used; then the same fleet in lockstep for robot-steps per second.

CPU is a share of one core over the run after start-up (the first fifth of the wall time is left out:
imports and priming), read from ``/proc/<pid>/stat``.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from apfnav.common.messages import RunSummary, summary_from_json
from apfnav.common.processes import ManagedProcess, ProcessGroup, apfnav_argv
from apfnav.common.scenario import Fleet, bundled_fleet_names, bundled_scenario_dir, load_world
from apfnav.tools.bench.fleets import fleet_toml, random_fleet, scale_fleet
from apfnav.tools.bench.orca import MISSING_PYRVO, solve_with_orca
from apfnav.tools.launch import start_router

SCALE_ROBOTS = (1, 10, 50, 100, 200)
SHARDED_FROM = 100
#: At this many robots the run is repeated with planner and controller at nice 5: on 2 cores the three
#: processes want about 1.5 cores together, and the sim's clock then shares the rest with them.
NICE_AT = 50
PLANNERS_NICE = 5
TICKS_S = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process so far (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS_S


class CpuSampler:
    """Samples the CPU time of named processes twice a second on a thread of its own."""

    def __init__(self, processes: dict[str, ManagedProcess]) -> None:
        self.processes = processes
        self.samples: dict[str, list[tuple[float, float]]] = {name: [] for name in processes}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.5):
            now = time.monotonic()
            for name, process in self.processes.items():
                cpu = cpu_seconds(process.pid)
                if cpu is not None:
                    self.samples[name].append((now, cpu))

    def shares(self) -> dict[str, float | None]:
        """Each process's CPU share of one core, %, after start-up."""
        self._stop.set()
        self._thread.join()
        out: dict[str, float | None] = {}
        for name, samples in self.samples.items():
            if len(samples) < 3:
                out[name] = None
                continue
            first = samples[len(samples) // 5]
            last = samples[-1]
            out[name] = round(100.0 * (last[1] - first[1]) / (last[0] - first[0]), 1) if last[0] > first[0] else None
        return out


def _run_fleet(
    env: dict, path: Path, sim_args: list[str], shards: int, timeout_s: float, nice: int = 0
) -> tuple[RunSummary, dict]:
    """One fleet run over a router of its own: (the sim's summary, CPU share per process); ``nice`` > 0
    runs planners and controller at that lower priority (the sim, which owns the clock, keeps its own)."""
    with (
        tempfile.TemporaryDirectory(prefix="apfnav-fleet-") as tmp,
        ProcessGroup(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as group,
    ):
        router = start_router(group)
        connection = ["--connect", router.endpoint]
        members: dict[str, ManagedProcess] = {"router": group.get("router")}
        for k in range(1, shards + 1):
            shard = ["--shard", f"{k}/{shards}"] if shards > 1 else []
            name = "apf" if shards == 1 else f"apf {k}/{shards}"
            members[name] = group.start(name, apfnav_argv("apf", str(path), *shard, *connection))
        members["lyapunov"] = group.start("lyapunov", apfnav_argv("lyapunov", str(path), *connection))
        lockstep = ["--lockstep"] if "--lockstep" in sim_args else []
        members["navigator"] = group.start("navigator", apfnav_argv("navigator", str(path), *lockstep, *connection))
        summary_path = Path(tmp) / "summary.json"
        argv = apfnav_argv("sim", str(path), *sim_args, "--summary", str(summary_path), *connection)
        members["sim"] = group.start("sim", argv)
        for name, process in members.items():
            if nice and name not in ("sim", "router"):
                os.setpriority(os.PRIO_PROCESS, process.pid, nice)
        sampler = CpuSampler(members)
        members["sim"].popen.wait(timeout=timeout_s)
        shares = sampler.shares()
        return summary_from_json(summary_path.read_bytes()), shares


def scale(env: dict, quick: bool) -> dict:
    """The real-time and lockstep scale tables."""
    counts = (1, 10) if quick else SCALE_ROBOTS
    run_s = 5.0 if quick else 60.0
    realtime, lockstep = [], []
    with tempfile.TemporaryDirectory(prefix="apfnav-scale-") as folder:
        for count in counts:
            path = Path(folder) / f"scale{count}.toml"
            path.write_text(fleet_toml(scale_fleet(count)))
            variants = [(1, 0), (2, 0)] if count >= SHARDED_FROM else [(1, 0)]
            variants += [(1, PLANNERS_NICE)] if count == NICE_AT else []
            for shards, nice in variants:
                limit = ["--time-limit-s", str(run_s)]
                summary, cpu = _run_fleet(env, path, limit, shards, run_s * 3 + 120, nice)
                lat = summary.loop_latency_us
                realtime.append(
                    {
                        "robots": count,
                        "planners": shards,
                        "planners_nice": nice,
                        "sim_s": summary.sim_time_s,
                        "steps": summary.steps,
                        "overruns": summary.overruns,
                        "latency_p50_ms": lat and round(lat.p50 / 1000, 2),
                        "latency_p99_ms": lat and round(lat.p99 / 1000, 2),
                        "robot_contacts": summary.robot_collisions,
                        **{f"cpu_{name}_%": share for name, share in cpu.items()},
                    }
                )
            summary, _ = _run_fleet(env, path, ["--lockstep", "--time-limit-s", "2" if quick else "10"], 1, 600)
            lockstep.append(
                {
                    "robots": count,
                    "steps_per_s": summary.steps_per_s,
                    "robot_steps_per_s": round(summary.steps_per_s * count, 1),
                    "lockstep_timeouts": summary.lockstep_timeouts,
                }
            )
    return {"run_s": run_s, "realtime": realtime, "lockstep": lockstep}


def _orca(fleet: Fleet) -> dict:
    try:
        result = solve_with_orca(
            [(r.name, (r.start.x, r.start.y), (r.goal.x, r.goal.y)) for r in fleet.robots],
            radius_m=fleet.robot_radius,
            time_limit_s=fleet.time_limit_s,
        )
    except RuntimeError as exc:  # no orca extra: the row says so, the rest of the bench goes on
        return {"orca_all_in_s": str(exc) if str(exc) == MISSING_PYRVO else f"error: {exc}"}
    return {"orca_all_in_s": result.time_all_arrived_s, "orca_min_separation_m": round(result.min_separation_m, 3)}


def suite(env: dict, quick: bool) -> list[dict]:
    """The fleet scenarios in lockstep and real time x2 (lockstep swap2 and cross4 only when quick), beside ORCA."""
    with tempfile.TemporaryDirectory(prefix="apfnav-fleets-") as folder:
        random12 = Path(folder) / "fleet_random12.toml"
        random12.write_text(fleet_toml(random_fleet(12, 12)))
        paths = [bundled_scenario_dir() / f"{name}.toml" for name in bundled_fleet_names()] + [random12]
        if quick:
            paths = [p for p in paths if p.stem in ("fleet_swap2", "fleet_cross4")]
        clocks = [("lockstep", ["--lockstep"])] + ([] if quick else [("realtime x2", ["--speed", "2"])])
        rows = []
        for path in paths:
            fleet = load_world(path)
            assert not fleet.solo
            orca = _orca(fleet)
            for clock, clock_args in clocks:
                done = subprocess.run(
                    apfnav_argv("run", str(path), *clock_args, "--json", "--quiet"),
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=fleet.time_limit_s + 180,
                )
                summary = summary_from_json(done.stdout.strip().splitlines()[-1])
                rows.append(
                    {
                        "scenario": fleet.name,
                        "robots": len(fleet.robots),
                        "clock": clock,
                        "outcome": summary.outcome,
                        "all_in_s": summary.time_to_goal_s,
                        "min_clearance_m": summary.min_clearance_m and round(summary.min_clearance_m, 3),
                        "robot_contacts": summary.robot_collisions,
                        **orca,
                    }
                )
        return rows


def fleets(env: dict, quick: bool) -> dict:
    return {"suite": suite(env, quick), "scale": scale(env, quick)}
