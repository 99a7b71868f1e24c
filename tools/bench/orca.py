"""An ORCA anchor for the fleet scenarios: the same starts and goals solved by RVO2, not by apfnav.

ORCA (optimal reciprocal collision avoidance) is J. van den Berg, S. J. Guy, M. Lin and D. Manocha,
"Reciprocal n-body collision avoidance", Robotics Research (ISRR 2009), Springer Tracts in Advanced
Robotics 70, 2011. Each agent takes half the responsibility for every pairwise collision within the time
horizon: the other agents give half-planes of allowed velocities, and a small linear program picks the
allowed velocity nearest the preferred one. It runs here through ``pyrvo`` (the ``orca`` extra,
``pip install 'apfnav[orca]'``), a pybind11 binding of UNC's RVO2 C++ library (2.0.3, float32).

ORCA's model is a holonomic disc that may take any velocity up to ``v_max`` at once. It ignores the
Waffle Pi's heading (a differential drive cannot move sideways), its acceleration limits and its sensing:
every agent knows every other's position and velocity exactly. So this is an anchor - what a well-known
reciprocal planner achieves on the same geometry - not a like-for-like comparison.

Parameters of :func:`solve_with_orca` (metres, metres per second, seconds):

- ``radius_m``: each robot's disc; the separation reported is measured against it.
- ``v_max_mps``: ORCA's maximum speed (the Waffle Pi's 0.26 m/s).
- ``period_s``: ORCA's time step (the control period, 50 Hz).
- ``time_limit_s``: when the run gives up.
- ``goal_tolerance_m``: a robot has arrived the first time its centre is this close to its goal.
- ``neighbor_dist_m``: how far away another agent is still taken into account.
- ``time_horizon_s``: how far ahead ORCA keeps velocities collision-free; longer is more cautious.
- ``safety_margin_m``: added to the radius ORCA plans with, not to the one separation is measured
  against. ORCA is collision-free only up to contact: with no margin it drives discs into touching and
  float32 round-off leaves overlaps of up to ~5e-5 m. The default 0.01 m keeps about 0.02 m between
  bodies, the ``min_clearance_m`` the fleet scenarios ask of apfnav.
- ``perturbation``, ``seed``: the symmetry breaking (below).

Symmetry breaking. In an exactly symmetric scene ORCA deadlocks: two robots head-on each take half of the
avoidance, both velocities become zero and they stand nose to nose for ever; eight on a circle close into a
touching ring round the centre and stop. RVO2's examples add a random perturbation of up to 1e-4 m/s to
the preferred velocity each step; that frees a head-on swap but not the ring (a fresh random push each
step averages out). Here each robot instead gets one constant world-frame direction, drawn once from
``numpy.random.default_rng(seed)``, and its preferred velocity is offset along it by ``perturbation``
times its preferred speed (so the offset vanishes at the goal and the robot still stops there). The
default 5 % frees every case tried; the times of symmetric scenes depend on it (circle-8 with seeds 0-4
takes 59-112 s at 2 %, 37-60 s at 5 %, 30-46 s at 10 %; the head-on swap 16-18 s at any), so report the
perturbation and seed with the result. ``perturbation=0`` gives plain ORCA.

Times are simulated seconds (steps × ``period_s``), not wall-clock time. A robot that has arrived stays
in the simulation with its preferred velocity still towards its goal, so it keeps taking its half of the
avoidance (ORCA's reciprocity assumes it does) and may be nudged off its goal after arriving; its arrival
time is the first time it was within the tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType

import numpy as np

#: The one-line message when the ``orca`` extra is missing.
MISSING_PYRVO = "ORCA comparison needs the orca extra: pip install 'apfnav[orca]'"

#: A robot of the fleet: (name, start (x, y), goal (x, y)), metres.
Robot = tuple[str, tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class OrcaResult:
    """One ORCA run: whether and when every robot arrived, and the closest the bodies came."""

    #: Every robot came within the goal tolerance before the time limit.
    reached: bool
    #: The simulated time the last robot arrived (None when one never did).
    time_all_arrived_s: float | None
    #: The smallest body-to-body clearance (centre distance minus both radii) over the run; inf for one robot.
    min_separation_m: float
    #: ORCA steps taken.
    steps: int
    #: Each robot's arrival time by name (None when it never arrived); 0.0 for one that started at its goal.
    arrival_s: dict[str, float | None]


def require_pyrvo() -> ModuleType:
    """The ``pyrvo`` module, or a RuntimeError with a one-line hint when the ``orca`` extra is not installed."""
    try:
        import pyrvo
    except ImportError:
        raise RuntimeError(MISSING_PYRVO) from None
    return pyrvo


def preferred_velocity(
    position: np.ndarray, goal: np.ndarray, v_max_mps: float, period_s: float
) -> tuple[float, float]:
    """Towards the goal at ``v_max_mps``, slowed so one period lands exactly on it."""
    dx, dy = float(goal[0] - position[0]), float(goal[1] - position[1])
    distance = math.hypot(dx, dy)
    if distance == 0.0:
        return 0.0, 0.0
    speed = min(v_max_mps, distance / period_s)
    return dx / distance * speed, dy / distance * speed


def min_body_clearance(positions: np.ndarray, radius_m: float) -> float:
    """The smallest centre-to-centre distance minus two radii over all pairs; inf for fewer than two."""
    if len(positions) < 2:
        return math.inf
    i, j = np.triu_indices(len(positions), k=1)
    gaps = np.hypot(*(positions[i] - positions[j]).T) - 2.0 * radius_m
    return float(gaps.min())


def _check_arguments(names: list[str], values: tuple[float, ...], allow_zero: bool = False) -> None:
    if len(set(names)) != len(names):
        raise ValueError(f"robot names must be unique, got {names}")
    if allow_zero and min(values) < 0:
        raise ValueError("time_limit_s, goal_tolerance_m, safety_margin_m and perturbation must not be negative")
    if not allow_zero and min(values) <= 0:
        raise ValueError("radius_m, v_max_mps, period_s and time_horizon_s must be positive")


def _positions(sim: object, n: int) -> np.ndarray:
    points = [sim.get_agent_position(k) for k in range(n)]  # type: ignore[attr-defined]
    return np.array([(p.x, p.y) for p in points], dtype=float).reshape(n, 2)


def _simulator(starts: Sequence[tuple[float, float]], period_s: float, agent: tuple) -> object:
    """An RVO2 simulator with one agent per start; ``agent`` is add_agent's (neighborDist, maxNeighbors,
    timeHorizon, timeHorizonObst, radius, maxSpeed)."""
    pyrvo = require_pyrvo()
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(period_s)
    for start in starts:
        sim.add_agent((float(start[0]), float(start[1])), *agent)
    return sim


def solve_with_orca(
    robots: Sequence[Robot],
    *,
    radius_m: float = 0.22,
    v_max_mps: float = 0.26,
    period_s: float = 0.02,
    time_limit_s: float = 120.0,
    goal_tolerance_m: float = 0.05,
    neighbor_dist_m: float = 3.0,
    time_horizon_s: float = 2.0,
    safety_margin_m: float = 0.01,
    perturbation: float = 0.05,
    seed: int = 0,
) -> OrcaResult:
    """Drive ``robots`` (name, start, goal) from start to goal with ORCA (RVO2) as holonomic discs.

    ORCA is holonomic and ignores the Waffle Pi's heading and acceleration limits, so the result is an
    anchor for apfnav's fleets, not a like-for-like. Each step every robot prefers the velocity towards
    its goal, capped at ``v_max_mps`` and at distance / ``period_s`` (so it lands on the goal), offset by
    the seeded symmetry-breaking perturbation; ORCA picks the nearest collision-free velocity and moves
    every agent one period, until all arrived or ``time_limit_s`` (simulated seconds). The module
    docstring explains every parameter; raises RuntimeError without pyrvo."""
    names = [name for name, _, _ in robots]
    _check_arguments(names, (radius_m, v_max_mps, period_s, time_horizon_s))
    _check_arguments(names, (time_limit_s, goal_tolerance_m, safety_margin_m, perturbation), allow_zero=True)
    n = len(robots)
    goals = np.array([goal for _, _, goal in robots], dtype=float).reshape(n, 2)
    angles = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, n)
    nudges = perturbation * np.column_stack([np.cos(angles), np.sin(angles)])
    agent = (neighbor_dist_m, max(n - 1, 1), time_horizon_s, time_horizon_s, radius_m + safety_margin_m, v_max_mps)
    sim = _simulator([start for _, start, _ in robots], period_s, agent)

    arrival: list[float | None] = [None] * n

    def mark_arrivals(at: np.ndarray, time_s: float) -> None:
        for k in np.flatnonzero(np.hypot(*(goals - at).T) <= goal_tolerance_m):
            arrival[k] = time_s if arrival[k] is None else arrival[k]

    at = _positions(sim, n)
    min_sep = min_body_clearance(at, radius_m)
    mark_arrivals(at, 0.0)
    max_steps = math.floor(time_limit_s / period_s + 1e-9)
    steps = 0
    while steps < max_steps and any(a is None for a in arrival):
        for k in range(n):
            vx, vy = preferred_velocity(at[k], goals[k], v_max_mps, period_s)
            speed = math.hypot(vx, vy)
            sim.set_agent_pref_velocity(k, (vx + speed * nudges[k, 0], vy + speed * nudges[k, 1]))
        sim.do_step()
        steps += 1
        at = _positions(sim, n)
        min_sep = min(min_sep, min_body_clearance(at, radius_m))
        # steps × period, not sim.get_global_time(): RVO2 sums float32 time steps (119.992 s after 6000).
        mark_arrivals(at, round(steps * period_s, 9))

    done = [a for a in arrival if a is not None]
    all_in = len(done) == n
    arrivals = dict(zip(names, arrival, strict=True))
    return OrcaResult(all_in, max(done, default=0.0) if all_in else None, min_sep, steps, arrivals)
