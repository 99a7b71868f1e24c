"""Desired pose → velocity command: the Lyapunov controller's pure core (no I/O, no clock).

Aicardi et al. (1995) with the corrected signs of docs/contract/equations.md. With Δ = p_des − p:

(L1) d = ‖Δ‖, β = atan2(Δ_y, Δ_x), α = wrap(β − φ), ψ = wrap(β − φ_des)
(L2) error kinematics ḋ = −v cos α, α̇ = −ω + (v/d) sin α, ψ̇ = (v/d) sin α
(L3) v = k1 d cos α,  ω = k2 α + k1 cos α (sin α / α)(α + q2 ψ)
(L4) V = ½ (q1 d² + α² + q2 ψ²),  V̇ = −q1 k1 d² cos² α − k2 α² ≤ 0
(L5) saturation by one common factor s = min(1, v_max/|v|, ω_max/|ω|): V̇ scales by s ≥ 0,
     so it stays ≤ 0 (clipping v and ω separately would not).
(L5s) smooth profile: no fast turn on the spot. |ω| ≤ ω_spin + v_reach/r_turn, v_reach the speed the
     base reaches this period, min(|s v|, |v_odom| + a_max τ); enforced by lowering the same common
     factor, so V̇ ≤ 0 still holds. Turning faster than ω_spin needs forward speed (radius ≥ r_turn).

Stability in practice: k1 τ < 1, k2/k1 > 0.2172; for a fixed target at rate 1/τ, k1² q2 τ < k2.
(L6) k1 is scheduled on the measured odometry period, and (L7) a sampled-data guard keeps V from
rising over a held period, so 10–50 Hz robots stay stable.

The goal checker is (C1) of :mod:`apfnav.common.field`; the collision monitor's
clearances are (G1) and (G3) of :mod:`apfnav.common.geometry`.
:class:`CommandMatcher` pairs desired poses with the odometry they answer.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Annotated

import msgspec
import numpy as np

from apfnav.common.episode import AnswerCache, StampOrder, remember
from apfnav.common.field import at_rest, check_goal, heading_error, period_from_stamps
from apfnav.common.fleet import Neighbours
from apfnav.common.geometry import approaching_bounds, arc_step, wrap_angle
from apfnav.common.messages import DesiredPose, Goal, ObstacleMap, Odometry, Tracks, Twist, TwistState
from apfnav.common.obstacles import Layer, ObstacleFeed, Obstacles, ObstacleSource
from apfnav.common.scan import PlacedScan
from apfnav.common.settings import DEFAULT_PROFILE, Positive, Profile
from apfnav.common.zones import SPEED_ZONE_REACH_M, Zones


class LyapunovConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Controller gains (docs/contract/equations.md) and the goal checker's thresholds."""

    k1: float = 40.0
    k2: float = 10.0
    q1: float = 1.0
    q2: float = 1.0
    v_max_mps: float = 0.26
    omega_max_rad_s: float = 1.82
    #: Below this |v| (and |ω| below ``rest_omega_rad_s``) the robot counts as at rest.
    rest_speed_mps: float = 0.002
    rest_omega_rad_s: float = 0.05
    #: Final-heading alignment (only when the goal has a heading): proportional gain and tolerance.
    k_heading: float = 2.0
    heading_tolerance_rad: float = 0.05
    #: The odometry period the gains were tuned for (50 Hz); slower odometry schedules k1 down (L6).
    nominal_period_s: float = 0.02
    #: (L5s) turn-rate cap ω_spin + |v|/r_turn, in the common factor; None: only ω_max (the paper's).
    spin_omega_max_rad_s: float | None = None
    turn_radius_m: float = 0.25
    #: The base's linear acceleration limit (TurtleBot3: 1.0 m/s²): (L5s) counts only the speed it can reach.
    linear_accel_mps2: float = 1.0


def smooth_lyapunov_config() -> LyapunovConfig:
    """The default profile's controller: (L5s) with ω_spin = 0.8 rad/s and r_turn = 0.25 m.

    On the spot the robot turns at most 0.8 rad/s (under half the Waffle Pi's 1.82 rad/s limit);
    faster only while moving, on a radius of at least 0.25 m, so it arcs instead of spinning.
    """
    return msgspec.structs.replace(LyapunovConfig(), spin_omega_max_rad_s=0.8, turn_radius_m=0.25)


@dataclass(frozen=True)
class ControlOutput:
    """One evaluation of (L1)–(L5)."""

    v: float
    omega: float
    d: float
    alpha: float
    psi: float
    lyapunov_v: float


def lyapunov_value(d: float, alpha: float, psi: float, q1: float = 1.0, q2: float = 1.0) -> float:
    """(L4) V = ½ (q1 d² + α² + q2 ψ²)."""
    return 0.5 * (q1 * d * d + alpha * alpha + q2 * psi * psi)


def error_state(
    x: float, y: float, theta: float, x_des: float, y_des: float, theta_des: float
) -> tuple[float, float, float]:
    """(L1): (d, α, ψ) of the robot at (x, y, θ) relative to the target pose."""
    dx, dy = x_des - x, y_des - y
    d = math.hypot(dx, dy)
    beta = math.atan2(dy, dx)
    return d, wrap_angle(beta - theta), wrap_angle(beta - theta_des)


def scheduled_k1(config: LyapunovConfig, period_s: float) -> float:
    """(L6): k1 for odometry every ``period_s``.

    Up to the nominal period the tuned k1 (the suite's envelopes were tuned there, and the
    common-factor saturation keeps it stable in practice). Slower odometry gets the largest k1
    within both discrete conditions with margin: k1 τ ≤ 0.8 and k1² q2 τ ≤ 0.9² k2.
    """
    if period_s <= config.nominal_period_s * (1.0 + 1e-6):
        return config.k1
    return min(config.k1, 0.8 / period_s, 0.9 * math.sqrt(config.k2 / (config.q2 * period_s)))


def control_law(
    x: float,
    y: float,
    theta: float,
    x_des: float,
    y_des: float,
    theta_des: float,
    config: LyapunovConfig,
    k1: float | None = None,
) -> ControlOutput:
    """(L1), (L3)–(L5): the saturated command driving (x, y, θ) to the target pose (``k1``: (L6)'s, if given)."""
    d, alpha, psi = error_state(x, y, theta, x_des, y_des, theta_des)
    if d < 1e-9:
        # On the target α is undefined; stand still (V's d-term is already zero).
        return ControlOutput(0.0, 0.0, d, 0.0, 0.0, lyapunov_value(0.0, 0.0, 0.0, config.q1, config.q2))
    k1, k2, q2 = config.k1 if k1 is None else k1, config.k2, config.q2
    cos_a = math.cos(alpha)
    sinc_a = math.sin(alpha) / alpha if abs(alpha) > 1e-9 else 1.0
    v = k1 * d * cos_a
    omega = k2 * alpha + k1 * cos_a * sinc_a * (alpha + q2 * psi)
    scale = 1.0
    if abs(v) > config.v_max_mps:
        scale = config.v_max_mps / abs(v)
    if abs(omega) * scale > config.omega_max_rad_s:
        scale = config.omega_max_rad_s / abs(omega)
    return ControlOutput(v * scale, omega * scale, d, alpha, psi, lyapunov_value(d, alpha, psi, config.q1, q2))


def spin_limit_scale(v: float, omega: float, v_now: float, config: LyapunovConfig, period_s: float) -> float:
    """(L5s): the common factor s' ≤ 1 that keeps (s'v, s'ω) within the turn-rate cap (1 without one)."""
    spin = config.spin_omega_max_rad_s
    if spin is None or omega == 0.0:
        return 1.0
    r = config.turn_radius_m
    reach = abs(v_now) + config.linear_accel_mps2 * period_s
    scale = min(1.0, (spin + reach / r) / abs(omega))  # s'|ω| ≤ ω_spin + (|v_odom| + a τ)/r
    excess = abs(omega) - abs(v) / r
    if excess > 0.0:
        scale = min(scale, spin / excess)  # s'|ω| ≤ ω_spin + s'|v|/r
    return scale


def sampled_control_law(
    x: float,
    y: float,
    theta: float,
    x_des: float,
    y_des: float,
    theta_des: float,
    config: LyapunovConfig,
    period_s: float,
) -> ControlOutput:
    """The command for odometry every ``period_s``: (L1)–(L5) with (L6)'s k1, then (L7).

    (L7) sampled-data guard: held for a whole period, a command may overshoot where the
    continuous V̇ ≤ 0 no longer covers the step. The controller knows the plant (the exact
    arc step (G4)), so it scales v and ω by one common factor (halving, like the saturation
    it keeps the command's direction) until the step does not increase V. At the tuned period
    neither applies and the result is (L1)–(L5) exactly.
    """
    out = control_law(x, y, theta, x_des, y_des, theta_des, config, scheduled_k1(config, period_s))
    if period_s <= config.nominal_period_s * (1.0 + 1e-6):
        return out
    scale = 1.0
    for _ in range(16):
        nx, ny, ntheta = arc_step(x, y, theta, scale * out.v, scale * out.omega, period_s)
        d, alpha, psi = error_state(nx, ny, ntheta, x_des, y_des, theta_des)
        if lyapunov_value(d, alpha, psi, config.q1, config.q2) <= out.lyapunov_v:
            break
        scale *= 0.5
    else:
        scale = 0.0
    return ControlOutput(scale * out.v, scale * out.omega, out.d, out.alpha, out.psi, out.lyapunov_v)


#: The collision monitor's default stop zone around the body, m.
DEFAULT_STOP_DISTANCE_M = 0.05
#: (M1): a tracked mover the commanded motion would bring into the stop zone within this long is not driven at, s.
TIME_TO_CONTACT_S = 1.0


def time_to_contact(
    dpx: np.ndarray, dpy: np.ndarray, dvx: np.ndarray | float, dvy: np.ndarray | float, reach: np.ndarray
) -> np.ndarray:
    """(M1): the first t ≥ 0 with ‖Δp + Δv t‖ ≤ reach (0 already within it; inf: never, moving apart)."""
    a = dvx * dvx + dvy * dvy
    b = dpx * dvx + dpy * dvy
    c = dpx * dpx + dpy * dpy - reach * reach
    disc = b * b - a * c
    meets = (b < 0.0) & (disc >= 0.0) & (a > 1e-12)
    t = np.where(meets, (-b - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, 1e-12), np.inf)
    return np.where(c <= 0.0, 0.0, t)


#: The scan's returns this far beyond the stop zone are watched too (the body moves between scans).
SCAN_MARGIN_M = 0.3


class CollisionMonitor:
    """A stop zone around the body: no motion towards anything closer than ``stop_distance_m``.

    Whatever the planner asks, a forward (or backward) speed that moves the body
    towards a circle or wall whose clearance is below the stop distance is
    zeroed; turning in place and moving away stay allowed, so the robot can
    always leave the zone. A fleet's other robots (``others`` of :meth:`blocks`, as the fleet
    table carries them forward to this odometry) are circles of their own radius, in every
    obstacle source: the map does not list them.
    """

    def __init__(self, stop_distance_m: float = DEFAULT_STOP_DISTANCE_M, robot_radius_m: float = 0.22) -> None:
        self.stop_distance_m = stop_distance_m
        self.robot_radius_m = robot_radius_m
        self.obstacles = Obstacles.none(robot_radius_m)

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """What to watch (O2): the map's circles, walls and workspace, the scan's returns as points, or both."""
        self.obstacles = obstacles

    def set_obstacle_map(self, obstacle_map: ObstacleMap) -> None:
        self.set_obstacles(Obstacles.of_map(obstacle_map, self.robot_radius_m))

    @property
    def neighbour_reach_m(self) -> float:
        """Another robot whose centre lies farther than this plus its radius cannot be in the stop zone."""
        return self.stop_distance_m + self.robot_radius_m

    @property
    def scan_reach_m(self) -> float:
        """Returns farther than this from the body's centre cannot be in the stop zone before the next scan."""
        return self.stop_distance_m + self.robot_radius_m + SCAN_MARGIN_M

    def blocks(
        self,
        x: float,
        y: float,
        theta: float,
        v: float,
        others: np.ndarray | None = None,
        movers: np.ndarray | None = None,
    ) -> bool:
        """True when driving at ``v`` along heading ``theta`` approaches something inside the stop zone, or
        (M1) brings a tracked mover into it sooner than standing still would, within :data:`TIME_TO_CONTACT_S`;
        ``others``: (n, 5) rows (x, y, vx, vy, radius) of the fleet's other robots, ``movers`` the same of the
        tracked movers, both where they are now."""
        if v == 0.0 or self.stop_distance_m <= 0.0:
            return False
        ux, uy = math.copysign(1.0, v) * math.cos(theta), math.copysign(1.0, v) * math.sin(theta)
        if (
            movers is not None
            and len(movers)
            and self._drives_at(x, y, v * math.cos(theta), v * math.sin(theta), movers)
        ):
            return True
        if others is not None and len(others):
            dx, dy = x - others[:, 0], y - others[:, 1]
            gap = np.hypot(dx, dy)
            clearance = gap - others[:, 4] - self.robot_radius_m
            if np.any((clearance < self.stop_distance_m) & (dx * ux + dy * uy < 0.0)):
                return True
        obstacles = self.obstacles
        circles, walls = obstacles.near(x, y, self.stop_distance_m)  # all of them, or the buckets' near ones
        if obstacles.cx.size and (isinstance(circles, slice) or circles.size):
            clearance, nx, ny = obstacles.circle_clearances(x, y, circles)
            # n_i points from the obstacle to the robot: moving against it is moving towards the obstacle.
            if np.any((clearance < self.stop_distance_m) & (nx * ux + ny * uy < 0.0)):
                return True
        if obstacles.x1.size and (isinstance(walls, slice) or walls.size):
            clearance, nx, ny = obstacles.wall_clearances(x, y, walls)
            if np.any((clearance < self.stop_distance_m) & (nx * ux + ny * uy < 0.0)):
                return True
        if obstacles.workspace is None:
            return False
        return approaching_bounds(x, y, ux, uy, obstacles.workspace, self.robot_radius_m, self.stop_distance_m)

    def _drives_at(self, x: float, y: float, vx: float, vy: float, movers: np.ndarray) -> bool:
        """(M1): does moving at (vx, vy) bring a mover into the stop zone within the horizon, sooner than
        standing still (one that is already in it: does it close on its centre)?"""
        dpx, dpy = x - movers[:, 0], y - movers[:, 1]
        reach = movers[:, 4] + self.robot_radius_m + self.stop_distance_m
        driving = time_to_contact(dpx, dpy, vx - movers[:, 2], vy - movers[:, 3], reach)
        resting = time_to_contact(dpx, dpy, -movers[:, 2], -movers[:, 3], reach)
        sooner = (driving < TIME_TO_CONTACT_S) & (driving < resting)
        closing = (resting == 0.0) & (dpx * vx + dpy * vy < 0.0)
        return bool(np.any(sooner | closing))


def monitor_scan_circles(placed: PlacedScan) -> Layer:
    """The monitor's obstacle layer: every return near the body, as a point (radius 0)."""
    return Layer(placed.xs, placed.ys, np.zeros(len(placed.xs)))


class Controller:
    """Tracks the APF's desired poses and decides when the goal is reached.

    States: ``waiting`` (no goal), ``tracking``, ``goal_reached`` (latched: the
    robot was at rest within the tolerance, and aligned when the goal has a
    heading), ``stalled`` (the planner reported a local minimum).

    ``zones``: in a speed zone (or within :data:`~apfnav.common.zones.SPEED_ZONE_REACH_M` of one) v_max
    is the zone's cap, through the same saturation (L5), so V̇ ≤ 0 still holds. ``neighbours``: a
    fleet member's view of the other robots (:meth:`~apfnav.common.fleet.FleetTable.neighbours`),
    which the collision monitor keeps out of the stop zone.
    """

    def __init__(
        self,
        config: LyapunovConfig | None = None,
        monitor: CollisionMonitor | None = None,
        zones: Zones | None = None,
        neighbours: Neighbours | None = None,
    ) -> None:
        self.config = config or LyapunovConfig()
        self.monitor = monitor or CollisionMonitor(stop_distance_m=0.0)
        self.zones = zones if zones is not None and zones.speed else None
        self.neighbours = neighbours
        self._capped: dict[float, LyapunovConfig] = {}
        self.goal: Goal | None = None
        self.state: TwistState = "waiting"
        self._aligning = False  # at rest within the tolerance, turning to the goal's heading
        self._stamps = StampOrder()
        #: The planner's tracked movers (x, y, vx, vy, radius, stamp rows), for (M1).
        self.movers = np.empty((0, 6))

    def set_movers(self, tracks: Tracks | None) -> None:
        """The newest ``<ns>/tracks`` (None: none, a new episode)."""
        rows = [] if tracks is None else [(t.x, t.y, t.vx, t.vy, t.radius, tracks.stamp) for t in tracks.tracks]
        self.movers = np.array(rows, dtype=float).reshape(-1, 6)

    def _movers_at(self, stamp: float) -> np.ndarray | None:
        """The tracked movers carried forward to ``stamp`` at constant velocity, as (x, y, vx, vy, radius) rows."""
        rows = self.movers
        if not len(rows):
            return None
        dt = np.maximum(stamp - rows[:, 5], 0.0)
        return np.column_stack([rows[:, 0] + rows[:, 2] * dt, rows[:, 1] + rows[:, 3] * dt, rows[:, 2:5]])

    def set_goal(self, goal: Goal | None) -> None:
        if goal != self.goal:
            self.goal = goal
            self.new_episode()

    def new_episode(self) -> None:
        """Forget a reached goal or a stall (the sim started a new run, or the goal changed)."""
        self.state = "tracking" if self.goal is not None else "waiting"
        self._aligning = False

    def command(self, odom: Odometry, desired: DesiredPose, behind_s: float = 0.0) -> Twist:
        """The Twist answering ``odom`` (whose stamp ``desired`` answers too); ``behind_s``: how far the
        newest odometry is ahead of ``odom`` (M2)."""
        cfg = self.config
        cap = self.lag_speed_cap(behind_s)
        if self.zones is not None and (zone := self.zones.speed_cap(odom.x, odom.y, SPEED_ZONE_REACH_M)) is not None:
            cap = zone if cap is None else min(cap, zone)
        if cap is not None:
            if cap not in self._capped:
                self._capped[cap] = msgspec.structs.replace(cfg, v_max_mps=min(cfg.v_max_mps, cap))
            cfg = self._capped[cap]
        previous = self._stamps.newest
        if self._stamps.observe(odom.stamp):
            previous = None
        period = period_from_stamps(previous, odom.stamp, cfg.nominal_period_s, 5.0)
        out = sampled_control_law(odom.x, odom.y, odom.theta, desired.x, desired.y, desired.theta, cfg, period)
        if cfg.spin_omega_max_rad_s is not None:
            s = spin_limit_scale(out.v, out.omega, odom.v, cfg, period)
            out = ControlOutput(s * out.v, s * out.omega, out.d, out.alpha, out.psi, out.lyapunov_v)
        goal = self.goal
        if goal is None:
            return self._twist(odom, 0.0, 0.0, out, "waiting")
        if self.state == "goal_reached":
            return self._twist(odom, 0.0, 0.0, out, "goal_reached")
        if desired.stalled:
            self.state = "stalled"
            return self._twist(odom, 0.0, 0.0, out, "stalled")
        if desired.unreachable:
            self.state = "unreachable"
            return self._twist(odom, 0.0, 0.0, out, "unreachable", detail=desired.detail)
        self.state = "tracking"
        check = check_goal(
            math.hypot(odom.x - goal.x, odom.y - goal.y),
            goal.tolerance_m,
            at_rest(odom.v, odom.omega, cfg.rest_speed_mps, cfg.rest_omega_rad_s),
            self._aligning,
            heading_error(goal.theta, odom.theta),
            cfg.heading_tolerance_rad,
        )
        if check.verdict == "reached":
            self.state = "goal_reached"
            return self._twist(odom, 0.0, 0.0, out, "goal_reached")
        if check.verdict == "align":
            # Turn in place to the final heading (the position is already within tolerance).
            self._aligning = True
            omega = max(-cfg.omega_max_rad_s, min(cfg.omega_max_rad_s, cfg.k_heading * check.heading_error_rad))
            return self._twist(odom, 0.0, omega, out, "tracking")
        self._aligning = False
        others = self.neighbours(odom, self.monitor.neighbour_reach_m) if self.neighbours is not None else None
        if self.monitor.blocks(odom.x, odom.y, odom.theta, out.v, others, self._movers_at(odom.stamp)):
            omega = out.omega
            if cfg.spin_omega_max_rad_s is not None:  # (L5s) with v = 0: turn on the spot at ω_spin at most
                omega = max(-cfg.spin_omega_max_rad_s, min(cfg.spin_omega_max_rad_s, omega))
            return self._twist(odom, 0.0, omega, out, "tracking", safety_stop=True)
        return self._twist(odom, out.v, out.omega, out, "tracking")

    def hold(self, odom: Odometry) -> Twist:
        """A stop answering ``odom`` while there is no planner to follow."""
        return Twist(stamp=odom.stamp, v=0.0, omega=0.0, state="holding")

    @property
    def input_age_limit_s(self) -> float:
        """(M2) how far behind the newest odometry a command may answer at full speed: the time the robot
        takes at top speed to cross the monitor's stop distance (inf with no stop distance)."""
        stop_m = self.monitor.stop_distance_m
        return stop_m / self.config.v_max_mps if stop_m > 0.0 else math.inf

    def lag_speed_cap(self, behind_s: float) -> float | None:
        """(M2) v_max for a command answering odometry ``behind_s`` older than the newest: beyond
        :attr:`input_age_limit_s`, the speed that covers the stop distance in that time (rounded down to
        1 cm/s, so the capped configs stay few), so a robot driving on late answers is never farther from
        where the monitor checked it than the stop distance; None: no cap."""
        if behind_s <= self.input_age_limit_s:
            return None
        return math.floor(self.monitor.stop_distance_m / behind_s * 100.0) / 100.0

    @staticmethod
    def _twist(
        odom: Odometry,
        v: float,
        omega: float,
        out: ControlOutput,
        state: TwistState,
        safety_stop: bool = False,
        detail: str = "",
    ) -> Twist:
        return Twist(
            stamp=odom.stamp,
            v=v,
            omega=omega,
            d=out.d,
            alpha=out.alpha,
            psi=out.psi,
            lyapunov_v=out.lyapunov_v,
            state=state,
            safety_stop=safety_stop,
            detail=detail,
        )


#: Odometry kept for matching: far more than the few in flight at once.
MATCH_BUFFER = 64


class CommandMatcher:
    """Pairs each desired pose with the odometry of the same stamp, whichever arrives first.

    The command for stamp k is computed from odometry k and the desired pose
    answering k, so the result does not depend on arrival order (lockstep stays
    deterministic). A re-sent odometry gets the same command again; a stamp back
    to 0 starts a new episode; while the planner is not alive every odometry is
    answered with a stop. A pair that comes more than
    :attr:`Controller.input_age_limit_s` behind the newest odometry is driven slower
    (M2, :meth:`Controller.lag_speed_cap`: in real time, a graph that lags; in
    lockstep the newest is always the one answered). Each ``on_*`` returns the
    command to publish, or None.
    """

    def __init__(self, controller: Controller, buffer: int = MATCH_BUFFER) -> None:
        self.controller = controller
        self.planner_alive = False
        self._buffer = buffer
        self._odoms: OrderedDict[float, Odometry] = OrderedDict()
        self._pending: OrderedDict[float, DesiredPose] = OrderedDict()
        self._stamps = StampOrder()
        self._answers: AnswerCache[Twist] = AnswerCache()
        self._stop_state: TwistState = "waiting"
        self._newest_s = -math.inf
        #: Pairs answered slower because they came late (M2).
        self.late = 0

    def set_goal(self, goal: Goal) -> None:
        """The navigator's target: track it, or (it holds still) answer every odometry with a stop:
        ``waiting`` before any goal, ``stopping`` once one ended."""
        self.controller.set_goal(goal if goal.drives else None)
        self._stop_state = "waiting" if goal.status == "idle" else "stopping"
        self._answers.clear()

    def on_odom(self, odom: Odometry) -> Twist | None:
        if self._stamps.observe(odom.stamp):
            # A new episode: a latched goal_reached must not end it at once.
            self.controller.new_episode()
            self.controller.set_movers(None)
            self._odoms.clear()
            self._pending.clear()
            self._answers.clear()
            self._newest_s = -math.inf
        self._newest_s = max(self._newest_s, odom.stamp)
        if self.controller.goal is None:  # nothing to drive to: the planner has nothing to say
            cached = self._answers.get(odom.stamp)
            stop = Twist(stamp=odom.stamp, v=0.0, omega=0.0, state=self._stop_state)
            return cached if cached is not None else self._answers.put(stop)
        remember(self._odoms, odom.stamp, odom, self._buffer)
        desired = self._pending.pop(odom.stamp, None)
        if desired is not None:
            return self._answer(odom, desired)
        return None if self.planner_alive else self.controller.hold(odom)

    def on_tracks(self, tracks: Tracks) -> None:
        """The planner's tracked movers, for the monitor (M1); put before the desired pose they go with."""
        self.controller.set_movers(tracks)

    def on_desired(self, desired: DesiredPose) -> Twist | None:
        self.planner_alive = True  # a desired pose is proof of life, even before its token is seen
        odom = self._odoms.get(desired.stamp)
        if odom is None:
            remember(self._pending, desired.stamp, desired, self._buffer)
            return None
        return self._answer(odom, desired)

    def _answer(self, odom: Odometry, desired: DesiredPose) -> Twist:
        cached = self._answers.get(odom.stamp)
        if cached is not None:
            return cached
        behind_s = self._newest_s - odom.stamp
        command = self.controller.command(odom, desired, behind_s)
        if self.controller.lag_speed_cap(behind_s) is not None:  # the command's own test of lateness
            self.late += 1
            if command.state == "tracking":
                command = msgspec.structs.replace(command, detail=f"slowed: {behind_s:.2f} s behind the odometry")
        return self._answers.put(command)


def monitor_feed(monitor: CollisionMonitor, source: ObstacleSource) -> ObstacleFeed:
    """The monitor's obstacles: the map's when the source has one, and the scan's returns whatever the
    source (the safety layer: a map can be wrong, and it never lists what moves)."""
    return ObstacleFeed(
        source,
        monitor.robot_radius_m,
        monitor.set_obstacles,
        scan_reach_m=monitor.scan_reach_m,
        scan_circles=monitor_scan_circles,
        explained_by_map_m=None,
        safety=True,
    )


class ControllerSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The controller's flags (:mod:`apfnav.common.settings`): its profile, main gains (None: the profile's),
    the collision monitor's stop zone and whose liveliness it follows."""

    profile: Annotated[Profile, msgspec.Meta(description="smooth or paper")] = DEFAULT_PROFILE
    stop_distance_m: Annotated[
        float,
        msgspec.Meta(
            ge=0.0,
            lt=10.0,
            description="collision monitor: refuse to drive towards anything closer than this, m",
            extra={"aliases": ["--stop-distance"]},
        ),
    ] = DEFAULT_STOP_DISTANCE_M
    planner: Annotated[
        str, msgspec.Meta(description="service whose liveliness the controller follows", extra={"metavar": "SERVICE"})
    ] = "apf"
    k1: Annotated[Positive | None, msgspec.Meta(description="distance gain k1 (40 in both profiles)")] = None
    k2: Annotated[Positive | None, msgspec.Meta(description="heading gain k2 (10 in both profiles)")] = None

    def lyapunov_config(self) -> LyapunovConfig:
        base = smooth_lyapunov_config() if self.profile == "smooth" else LyapunovConfig()
        k1 = base.k1 if self.k1 is None else self.k1
        return msgspec.structs.replace(base, k1=k1, k2=base.k2 if self.k2 is None else self.k2)

    def controller(
        self,
        robot_radius_m: float,
        zones: Zones | None = None,
        neighbours: Neighbours | None = None,
    ) -> Controller:
        monitor = CollisionMonitor(stop_distance_m=self.stop_distance_m, robot_radius_m=robot_radius_m)
        return Controller(self.lyapunov_config(), monitor, zones, neighbours)
