"""The one world stepper: every robot of a world, one or many, stepped together (no I/O, no clock).

A one-robot scenario is a world of one (its member is unnamed, its keys stay ``<ns>/…``); a fleet's
robots are named. Each robot is a :class:`~apfnav.services.sim.core.WaffleSim` of its own one-robot
scenario with a :class:`~apfnav.services.sim.core.RunRecorder`; :class:`WorldSim` steps them together.
One step:

1. each robot's navigator target decided at this step (if any) is offered to its recorder (a goal
   that ended ends that robot's run: reached, stalled, unreachable, canceled once at rest), and its
   command (if any) is taken as the command in force;
2. every robot still running proposes its next pose; a robot whose run is over holds still, and stays
   in the world as an obstacle;
3. proposals are checked against each other (body to body, simultaneously: nobody moves first) and
   against the world; a robot in contact stops at its last free pose (its run ends in a collision),
   and the others' proposals are checked again against where it stayed;
4. the steps are committed and recorded; the episode ends when every robot's run is over (a step
   whose commands ended every run is not taken: nothing is left to move), on a fleet deadlock (two
   robots or more, none of which got 2 cm nearer its target, goal or waypoint, for ``deadlock_window_s``), or at the
   time limit. Robots whose planners reported stalls within reach of each other are a fleet
   deadlock too, and the summary's detail says so.

The lidar of each robot sees the others as moving circles; scans are staggered over the lidar
period (robot i fires on the steps ≡ i mod the period) so the sim's work per step stays even.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import msgspec
import numpy as np

from apfnav.common.messages import Goal, LaserScan, Odometry, RunSummary, Twist
from apfnav.common.scenario import SOLO, Fleet, Scenario
from apfnav.common.stats import LatencySketch
from apfnav.services.sim.core import Proposal, RunRecorder, SimConfig, WaffleSim

#: Stalled robots closer than this (bodies' clearance: the planners' neighbour reach) block each other.
DEADLOCK_REACH_M = 1.0


@dataclass
class DeadlockWatch:
    """Fleet deadlock: no running robot has come ``progress_m`` nearer its target for ``window_s`` of sim
    time. A robot's target is its goal, or its mission's waypoint: a new one (the last was reached) is progress."""

    window_s: float = 15.0
    progress_m: float = 0.02
    _best: dict[str, tuple[object, float]] | None = None
    _progress_at_s: float = 0.0

    def update(self, stamp_s: float, distances: dict[str, tuple[object, float]]) -> bool:
        """``distances``: each running robot's (target, distance to it)."""
        best = self._best if self._best is not None else {}
        progressed = False
        for name, (target, distance) in distances.items():
            was_target, was_best = best.get(name, (None, math.inf))
            if target != was_target or distance < was_best - self.progress_m:
                best[name] = (target, distance)
                progressed = True
        self._best = best
        if progressed or not distances:
            self._progress_at_s = stamp_s
        return bool(distances) and stamp_s - self._progress_at_s >= self.window_s


class WorldSim:
    """Every robot of a world in it, stepped together."""

    def __init__(
        self, world: Scenario | Fleet, config: SimConfig | None = None, deadlock_window_s: float = 15.0
    ) -> None:
        self.world = world
        self.config = config or SimConfig()
        self.members = world.members()
        self.names = list(self.members)
        self.robots: dict[str, WaffleSim] = {}
        self.recorders: dict[str, RunRecorder] = {}
        for i, (name, scenario) in enumerate(self.members.items()):
            sim = WaffleSim(scenario, self.config)
            sim.scan_phase = i % sim.scan_every_steps
            self.robots[name] = sim
            self.recorders[name] = RunRecorder(scenario, scenario.goal_tolerance_m, period_s=self.config.period_s)
        #: A world of one (an unnamed member): its summary is that robot's own.
        self.solo = world.solo
        self.radius_m = world.robot_radius
        #: Body-to-body contacts: each pair of robots that touched counts once.
        self.robot_collisions = 0
        self._touched_pairs: set[tuple[str, str]] = set()
        self.deadlock = DeadlockWatch(window_s=deadlock_window_s)
        self.outcome_detail: str | None = None  # set when the fleet ends as a whole (deadlock, time limit)
        self.step_index = 0

    # -- what the robots see ---------------------------------------------------
    @property
    def stamp(self) -> float:
        return self.step_index * self.config.period_s

    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        states = [sim.state for sim in self.robots.values()]
        return np.array([s.x for s in states]), np.array([s.y for s in states])

    def odometry(self) -> dict[str, Odometry]:
        return {name: sim.odometry() for name, sim in self.robots.items()}

    def scans(self) -> dict[str, LaserScan]:
        """The scans the robots take at this step (the robots whose lidar fires on it), each seeing the
        others as moving circles where they are now."""
        scans: dict[str, LaserScan] = {}
        firing = [i for i, sim in enumerate(self.robots.values()) if sim.fires_now]
        if not firing:
            return scans
        xs, ys = self._positions()
        radii = np.full(len(xs), self.radius_m)
        sims = list(self.robots.values())
        for i in firing:
            keep = np.arange(len(xs)) != i
            scans[self.names[i]] = sims[i].scan((xs[keep], ys[keep], radii[keep]))  # type: ignore[assignment]
        return scans

    @property
    def running(self) -> list[str]:
        """The robots whose runs are not over."""
        return [name for name in self.names if self.recorders[name].outcome is None]

    @property
    def outcome(self) -> str | None:
        """None while any robot runs (and the fleet did not end as a whole); then the fleet's outcome."""
        if self.outcome_detail is None and self.running:
            return None
        outcomes = [self.recorders[name].outcome for name in self.names]
        if all(o == "reached" for o in outcomes):
            return "reached"
        for worst in ("collision", "error", "unreachable", "stalled", "timeout", "canceled"):
            if worst in outcomes:
                return worst
        return "timeout"

    # -- stepping ------------------------------------------------------------
    def step(self, commands: dict[str, Twist | None], targets: dict[str, Goal] | None = None) -> None:
        """One period of the whole fleet under ``commands`` (a robot without one keeps its command in
        force) and the navigators' ``targets`` decided at this step (a goal that ended ends its run)."""
        for name, target in (targets or {}).items():
            if name in self.recorders:
                state = self.robots[name].state
                self.recorders[name].record_target(target, self.stamp, state.x, state.y)
        for name in self.running:
            command = commands.get(name)
            if command is not None:
                self.robots[name].accept_command(command)
        running = self.running
        if not running:  # the commands ended every run: nothing is left to step
            self._name_deadlock()
            return
        # Body to body is judged below, against where the others go.
        proposals: dict[str, Proposal] = {name: self.robots[name].propose() for name in running}
        collided = {name for name, p in proposals.items() if p.contact == "collision"}
        self._robot_contacts(proposals, collided)
        before = {name: replace(self.robots[name].state) for name in running}
        for name in self.names:
            sim = self.robots[name]
            if name not in proposals:
                sim.hold()
                continue
            result = sim.commit(proposals[name], name in collided, proposals[name].contact == "struck")
            self.recorders[name].record_step(before[name], sim.state, result, sim.stamp)
        self.step_index += 1
        self._check_end()

    def _robot_contacts(self, proposals: dict[str, Proposal], collided: set[str]) -> None:
        """Each proposal's clearance to the other robots' next bodies (a robot in contact, or not running,
        stays where it is); a robot that would overlap another is in contact. Repeated until no new
        contact appears (one that stays put may now be in another's way); counts new touching pairs."""
        names = self.names
        contact = 2.0 * self.radius_m
        while True:
            next_xy = np.array([self._next_xy(n, proposals, collided) for n in names]).reshape(-1, 2)
            gaps = np.hypot(*(next_xy[:, None, :] - next_xy[None, :, :]).transpose(2, 0, 1)) - contact
            np.fill_diagonal(gaps, np.inf)
            nearest = gaps.min(axis=1)
            new = False
            for i, name in enumerate(names):
                if name in proposals:
                    clearances = proposals[name].clearances
                    clearances.robots = min(float(nearest[i]), clearances.robots)  # the contact, not where it stayed
                    if nearest[i] < 0.0 and name not in collided:
                        collided.add(name)
                        new = True
            for i, j in zip(*np.nonzero(gaps < 0.0), strict=True):
                pair = (names[i], names[j])
                if i < j and pair not in self._touched_pairs:
                    self._touched_pairs.add(pair)
                    self.robot_collisions += 1
            if not new:
                return

    def _next_xy(self, name: str, proposals: dict[str, Proposal], collided: set[str]) -> tuple[float, float]:
        if name in proposals and name not in collided:
            return proposals[name].x, proposals[name].y
        st = self.robots[name].state
        return st.x, st.y

    def _check_end(self) -> None:
        running = self.running
        if not running:
            self._name_deadlock()
            return
        distances = {}
        for name in running:
            state, recorder = self.robots[name].state, self.recorders[name]
            distances[name] = (recorder.target, recorder.goal_distance(state.x, state.y))
        if len(self.names) > 1 and self.deadlock.update(self.stamp, distances):
            detail = (
                f"fleet deadlock: no robot got {self.deadlock.progress_m * 100:.0f} cm nearer its target for "
                f"{self.deadlock.window_s:g} s ({', '.join(running)} still out)"
            )
            expired = sum(self.robots[name].expired_commands for name in running)
            if expired:  # not robots in each other's way: a graph too slow to drive them
                detail += f"; {expired} commands came too late to be in force (the graph lags its odometry)"
            self.end_all("stalled", detail)
        elif self.stamp >= self.world.time_limit_s - 1e-9:
            self.end_all("timeout", f"time limit of {self.world.time_limit_s} s of sim time")

    def _name_deadlock(self) -> None:
        """Robots whose planners each reported a stall with another stalled robot within reach were
        waiting on each other: a fleet deadlock, said as such (a lone stall stays that robot's)."""
        stalled = [n for n in self.names if self.recorders[n].outcome == "stalled"]
        xy = {n: (self.robots[n].state.x, self.robots[n].state.y) for n in stalled}
        reach = 2.0 * self.radius_m + DEADLOCK_REACH_M
        locked = [a for a in stalled if any(b != a and math.dist(xy[a], xy[b]) < reach for b in stalled)]
        if locked and self.outcome_detail is None:
            self.outcome_detail = f"fleet deadlock: {', '.join(locked)} stalled within reach of each other"

    def end_all(self, outcome: str, detail: str) -> None:
        self.outcome_detail = detail
        for name in self.running:
            self.recorders[name].finish(outcome, detail)  # type: ignore[arg-type]

    # -- summary -------------------------------------------------------------
    def robot_summaries(
        self,
        *,
        wall_time_s: float,
        clock: str,
        speed: float,
        latencies: dict[str, LatencySketch],
        lockstep_timeouts: int = 0,
        overruns: int = 0,
        pacing_lateness: LatencySketch | None = None,
    ) -> dict[str, RunSummary]:
        """Each robot's own one-robot summary (its latencies those of its own commands)."""
        steps_per_s = self.step_index / wall_time_s if wall_time_s > 0 else 0.0
        robots: dict[str, RunSummary] = {}
        for name in self.names:
            recorder = self.recorders[name]
            recorder.latencies = latencies.get(name, LatencySketch())
            robots[name] = recorder.summary(
                self.robots[name],
                wall_time_s=wall_time_s,
                steps_per_s=steps_per_s,
                clock=clock,
                speed=speed,
                lockstep_timeouts=lockstep_timeouts,
                overruns=overruns,
                pacing_lateness=pacing_lateness,
            )
        return robots

    def summary(
        self,
        *,
        wall_time_s: float,
        clock: str,
        speed: float,
        latencies: dict[str, LatencySketch] | None = None,
        lockstep_timeouts: int = 0,
        overruns: int = 0,
        pacing_lateness: LatencySketch | None = None,
    ) -> RunSummary:
        """The world's summary (docs/contract/summary.md): a world of one, that robot's; a fleet's, with
        ``robots``, ``robot_collisions``, and the single-robot
        fields over the fleet: the last arrival, sums of lengths and counts, the smallest clearance, the final
        pose of the robot left farthest from its goal, latency percentiles over every robot's commands."""
        latencies = latencies or {}
        timing = {"lockstep_timeouts": lockstep_timeouts, "overruns": overruns, "pacing_lateness": pacing_lateness}
        robots = self.robot_summaries(
            wall_time_s=wall_time_s,
            clock=clock,
            speed=speed,
            latencies=latencies,
            **timing,  # type: ignore[arg-type]
        )
        if self.solo:
            return robots[SOLO]
        every = LatencySketch()
        for sketch in latencies.values():
            every.merge(sketch)
        return self._fleet_summary(robots, every)

    def _fleet_summary(self, robots: dict[str, RunSummary], latencies: LatencySketch) -> RunSummary:
        each = list(robots.values())
        # The final pose is the robot's left farthest from its goal; the clock's fields are the same in each.
        worst = max(each, key=lambda s: s.final_position_error_m)
        arrivals = [s.time_to_goal_s for s in each]
        clearances = [s.min_clearance_m for s in each if s.min_clearance_m is not None]
        outcome = self.outcome or "error"
        zoned = [s.max_speed_in_zones_mps for s in each if s.max_speed_in_zones_mps]
        details = [f"{n}: {s.outcome}" for n, s in robots.items() if s.outcome != "reached"]
        detail = self.outcome_detail or ("every robot reached its goal" if outcome == "reached" else "; ".join(details))
        return msgspec.structs.replace(
            worst,
            scenario=self.world.name,
            outcome=outcome,
            time_to_goal_s=max(arrivals) if all(a is not None for a in arrivals) else None,  # type: ignore[type-var]
            sim_time_s=round(self.stamp, 6),
            path_length_m=sum(s.path_length_m for s in each),
            min_clearance_m=min(clearances) if clearances else None,
            collisions=sum(s.collisions for s in each),
            struck=sum(s.struck for s in each),
            stalls=sum(s.stalls for s in each),
            steps=self.step_index,
            loop_latency_us=latencies.percentiles_us(),
            dwell_time_s=round(sum(s.dwell_time_s for s in each), 6),
            mean_abs_accel_mps2=sum(s.mean_abs_accel_mps2 for s in each) / len(each),
            detail=detail[:1000],
            stop_turn_events=sum(s.stop_turn_events for s in each),
            mean_abs_angular_accel_rad_s2=sum(s.mean_abs_angular_accel_rad_s2 for s in each) / len(each),
            path_ratio=None,
            robots=robots,
            robot_collisions=self.robot_collisions,
            waypoints=None,
            goals=None,
            keepout_violations=sum(s.keepout_violations for s in each),
            max_speed_in_zones_mps=[max(z) for z in zip(*zoned, strict=True)] if zoned else None,
        )
