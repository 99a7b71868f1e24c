"""Artificial potential field → desired pose: the APF's pure core (no I/O, no clock).

The equations are named functions in :mod:`apfnav.common.geometry` ((G1)
clearances) and :mod:`apfnav.common.field` ((A2)–(A7)); this module keeps only
what one evaluation needs between calls: the obstacle buffers, the goal, the
stall detector, the stamp order and the last answer.

(A1) clearance d_i = max(‖p − c_i‖ − r_i − r_b, d_min): (G1) clamped, so the field stays finite in contact;
     a wall is one term at its nearest point, d_j = max(dist(p, segment_j) − r_b, d_min) (G2).

Without (A5) the field is conservative: F = −∇U with U = U_att + f(ρ) Σ U_rep,i.
All obstacles are evaluated in one pass of numpy over preallocated buffers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import msgspec
import numpy as np

from apfnav.common.episode import AnswerCache, StampOrder
from apfnav.common.field import (
    attractive_force,
    conic_attractive_force,
    desired_heading,
    goal_factor,
    goal_factor_pull,
    neighbour_forces,
    period_from_stamps,
    point_mass_step,
    repulsive_magnitudes,
    route_hold,
    subgoal_pull,
    vortex_force,
)
from apfnav.common.fleet import Neighbours
from apfnav.common.geometry import circle_clearances, inside_circles
from apfnav.common.messages import (
    DesiredPose,
    Goal,
    LaserScan,
    ObstacleMap,
    Odometry,
    RoutePlan,
    Tracks,
    Workspace,
)
from apfnav.common.obstacles import Layer, ObstacleFeed, Obstacles, ObstacleSource
from apfnav.common.scan import PlacedScan, scan_points, sensor_at
from apfnav.common.settings import DEFAULT_PROFILE, Positive, Profile
from apfnav.common.tracking import MoverTracks, Returns, TrackerConfig
from apfnav.common.zones import Zones
from apfnav.services.apf.route import Attractor, RouteConfig, RouteGuide, window_around


class ApfConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """APF gains (docs/contract/equations.md, tuned for 50 Hz, τ = 0.02 s) and the remedies' switches."""

    k_att: float = 20.0
    k_rep: float = 0.2
    q_star_m: float = 0.5
    mass_kg: float = 1.8
    v_cap_mps: float = 0.325
    robot_radius_m: float = 0.22
    #: Clearances are clamped here so the field stays finite in contact.
    min_clearance_m: float = 1e-3
    #: Ge & Cui (2000) goal-distance factor (A4): makes a goal near an obstacle reachable.
    goal_factor: bool = True
    goal_factor_n: float = 2.0
    goal_factor_rho_ref_m: float = 1.0
    #: Goal-side vortex gain λ (A5); 0 turns it off.
    vortex_gain: float = 0.3
    #: (A5) none from an obstacle right behind the robot (the smooth profile's).
    vortex_ahead_only: bool = False
    #: (S4p) a scan's pieces as polylines (the smooth profile's); False: one point per piece (S4).
    scan_pieces: bool = False
    #: (S6) a new scan's obstacle layer takes over from the last one over this long, s; None: at once.
    scan_blend_s: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    #: τ used when consecutive odom stamps do not give one (first message, restart).
    nominal_period_s: float = 0.02
    #: τ is never taken larger than this many nominal periods (a gap after a restart).
    max_period_factor: float = 5.0
    #: Stall: best goal distance improves by < ``stall_progress_m`` in ``stall_window_s``.
    stall_detection: bool = True
    stall_window_s: float = 8.0
    stall_progress_m: float = 0.02
    goal_tolerance_m: float = 0.05
    #: (A2c) conic attraction beyond this goal distance; None: quadratic everywhere (the paper's field).
    conic_radius_m: float | None = None
    #: Routes (:mod:`apfnav.services.apf.route`): sub-goals out of traps, unreachable goals refused.
    routes: bool = False
    route: RouteConfig = RouteConfig()
    #: (A8) route hold κ: towards a sub-goal the field keeps at least this fraction of the pull along
    #: it; None: off (the repulsion may cancel the pull, and a gap the route threads becomes a stall).
    route_hold: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] | None = None
    #: Scan mode with routes: a return the route's grid has not seen standing still (a mover) counts as a
    #: circle of this radius, so the field keeps that much more room from what moves.
    moving_margin_m: float = 0.2
    #: (T0)–(T5), with routes: movers tracked from the scan, repelling from where they are going.
    track_movers: bool = False
    tracking: TrackerConfig = TrackerConfig()
    #: Fleets, (F1)–(F3): the other robots push from this far off (bodies' clearance) ...
    neighbour_q_star_m: float = 1.0
    #: ... with this gain ...
    neighbour_k_rep: float = 0.4
    #: ... and every robot veers to its right, by this fraction of that push, past one ahead that closes in.
    neighbour_side_gain: float = 1.0
    #: A neighbour within q_n moving faster than this is traffic: standing still then is waiting, not a stall.
    neighbour_moving_mps: float = 0.02

    def without_remedies(self) -> ApfConfig:
        """The plain Khatib field (no Ge–Cui factor, no vortex)."""
        return msgspec.structs.replace(self, goal_factor=False, vortex_gain=0.0)


#: A return this far outside another robot's body (where its last odometry puts it) is that robot's.
ROBOT_RETURN_M = 0.08
#: A scan is placed at its own odometry's pose, a few steps before the one it is placed at, at most this far.
SCAN_POSE_SLACK_M = 1.0

#: The smooth profile's pull far from the goal, N: (A2c) with ρ_c = 1 m.
SMOOTH_CONIC_RADIUS_M = 1.0
#: Its repulsion acts from 0.6 m off (2.3 s ahead at full speed; the paper's 0.5 m is 1.9 s) ...
SMOOTH_Q_STAR_M = 0.6
#: ... with a gain that balances the 20 N pull at 0.215 m of clearance (one obstacle, head on; see
#: :func:`balancing_clearance_m`). Picked by ``apfnav sweep`` over k_rep: 0.25 and 0.35 pass the
#: suite too, with less margin or slower through narrow_gap from the scan.
SMOOTH_K_REP = 0.3
#: (A8) κ: a quarter of the sub-goal's 20 N always drives along the route (`apfnav bench --only worlds`:
#: 0.25 reaches 90–100 % of solvable forests and circle fields from the map, against 84–89 % without).
SMOOTH_ROUTE_HOLD = 0.25
#: (S6) one LDS-01 period (5 Hz): each scan's layer has fully taken over when the next one comes.
SMOOTH_SCAN_BLEND_S = 0.2


def balancing_clearance_m(pull_n: float, k_rep: float, q_star_m: float) -> float:
    """The clearance d < q* at which (A3)'s ‖F_rep‖ equals ``pull_n`` (bisection: ‖F_rep‖ falls with d)."""
    lo, hi = 1e-4, q_star_m
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if k_rep * (1.0 / mid - 1.0 / q_star_m) / (mid * mid) > pull_n else (lo, mid)
    return 0.5 * (lo + hi)


def smooth_apf_config() -> ApfConfig:
    """The default profile's field: (A2c) conic attraction, repulsion scaled to it, routes (P1)–(P6).

    The paper's quadratic pull is 68 N at 3.4 m from the goal and outweighs the repulsion until the
    last 13 cm, where the heading swings round. A constant 20 N pull beyond 1 m, met by a repulsion
    that equals it at about 0.21 m of clearance and starts 0.6 m out, turns the robot early and
    gently; the route keeps a 0.45 m margin where the free space allows one and leads out of traps.
    """
    return msgspec.structs.replace(
        ApfConfig(),
        conic_radius_m=SMOOTH_CONIC_RADIUS_M,
        q_star_m=SMOOTH_Q_STAR_M,
        k_rep=SMOOTH_K_REP,
        routes=True,
        route_hold=SMOOTH_ROUTE_HOLD,
        vortex_ahead_only=True,
        scan_blend_s=SMOOTH_SCAN_BLEND_S,
        scan_pieces=True,
        track_movers=True,
    )


@dataclass(frozen=True)
class Forces:
    """The field at one point, newtons (unit mass-free gains as in docs/contract/equations.md)."""

    attractive: tuple[float, float]
    repulsive: tuple[float, float]  # A3 + A4 + A5 together
    net: tuple[float, float]


class StallDetector:
    """Local-minimum detector: too little progress towards the goal for too long.

    Stalled when, outside the goal tolerance, the best distance to the goal has
    improved by less than ``progress_m`` during the last ``window_s`` of sim time.
    """

    def __init__(self, window_s: float, progress_m: float, tolerance_m: float) -> None:
        self.window_s = window_s
        self.progress_m = progress_m
        self.tolerance_m = tolerance_m
        self.reset()

    def reset(self) -> None:
        self._best_m = math.inf
        self._best_at_s = 0.0
        self.stalled = False

    def restart_window(self, stamp_s: float) -> None:
        """The world changed: progress is measured afresh from ``stamp_s`` (not a stall yet)."""
        self._best_at_s = max(self._best_at_s, stamp_s)

    def update(self, stamp_s: float, goal_distance_m: float) -> bool:
        if goal_distance_m <= self.tolerance_m:
            self._best_m, self._best_at_s = goal_distance_m, stamp_s
            return self.stalled
        if goal_distance_m < self._best_m - self.progress_m or not math.isfinite(self._best_m):
            self._best_m, self._best_at_s = goal_distance_m, stamp_s
        elif stamp_s - self._best_at_s >= self.window_s:
            self.stalled = True
        return self.stalled


#: (S4p) each return is averaged with this many neighbours either side along its piece: the range noise
#: (σ = 1 cm) between returns under a centimetre apart makes a jagged polyline with random normals. One is
#: enough; more pulls a pillar's arc inwards (`paper_obstacle` from the scan: 0.252 m closest with one,
#: 0.249 with three; the suite's |dω/dt| and times do not get better past one).
PIECE_SMOOTHING = 1


def smoothed_along(xs: np.ndarray, ys: np.ndarray, piece: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """A moving average of ±``half`` points within each piece (a piece's ends average over what it has)."""
    if half <= 0 or len(xs) < 2:
        return xs, ys
    sx, sy, count = xs.copy(), ys.copy(), np.ones(len(xs))
    for k in range(1, min(half, len(xs) - 1) + 1):
        same = (piece[k:] == piece[:-k]).astype(float)  # pieces are contiguous: same ends, same piece
        sx[k:] += same * xs[:-k]
        sy[k:] += same * ys[:-k]
        sx[:-k] += same * xs[k:]
        sy[:-k] += same * ys[k:]
        count[k:] += same
        count[:-k] += same
    return sx / count, sy / count


def piece_segments(
    xs: np.ndarray, ys: np.ndarray, starts: np.ndarray, chosen: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """(S4p): the ``chosen`` pieces' polylines (points xs, ys in beam order, piece j from starts[j]) as wall
    segments between consecutive returns (a one-return piece: a point), with each segment's piece."""
    piece = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(xs))))
    xs, ys = smoothed_along(xs, ys, piece, PIECE_SMOOTHING)
    k = np.flatnonzero(piece[:-1] == piece[1:])
    singles = starts[np.diff(np.append(starts, len(xs))) == 1]
    first = np.concatenate([k, singles])
    last = np.concatenate([k + 1, singles])
    group = piece[first]
    take = chosen[group]
    first, last, group = first[take], last[take], group[take]
    return (xs[first], ys[first], xs[last], ys[last]), group


def nearest_of_each(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """The index of the smallest value in each group (groups in ascending order)."""
    order = np.lexsort((values, groups))
    sorted_groups = groups[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_groups[1:] != sorted_groups[:-1]
    return order[first]


#: (A1)'s answer: clamped clearances, normals, and which terms move (None: none).
InReach = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]


def _part(near: InReach, moving: bool) -> InReach:
    """The terms in reach that move (``moving``) or stand still."""
    d, nx, ny, flags = near
    if flags is None:
        return near if not moving else (d[:0], nx[:0], ny[:0], None)
    pick = flags if moving else ~flags
    return d[pick], nx[pick], ny[pick], flags[pick]


class FieldTerms:
    """One obstacle set as the field sees it: (A1) over its circles and walls, with the scratch buffers that
    evaluation needs (allocated once per set, so one step allocates nothing but its few terms)."""

    def __init__(self, obstacles: Obstacles, q_star_m: float, min_clearance_m: float) -> None:
        self.obstacles = obstacles
        self.q_star_m = q_star_m
        self.min_clearance_m = min_clearance_m
        n = len(obstacles.cx)
        # An obstacle matters when its centre is within grown radius + q*: compared squared, no sqrt over N.
        self._reach_sq = (obstacles.grown + q_star_m) ** 2
        self._dx, self._dy, self._d2, self._tmp = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        self._mask = np.empty(n, dtype=bool)

    def in_reach(self, x: float, y: float) -> InReach:
        """(A1): (clamped clearance d_i, n_x, n_y, moving_i or None) of the obstacles whose d_i < q*.

        A few obstacles: one pass of in-place numpy over all N circles (squared distances against
        precomputed squared reaches) selects those in reach. Many: the buckets' candidates near (x, y)
        (:class:`~apfnav.common.obstacles.NearIndex`) are measured the same way, so the same terms come out,
        bit for bit. (G1) and (G2) are evaluated on those.
        """
        obstacles = self.obstacles
        circles, walls = obstacles.near(x, y, self.q_star_m)
        if isinstance(circles, slice):
            dx, dy, d2 = self._dx, self._dy, self._d2
            np.subtract(x, obstacles.cx, out=dx)
            np.subtract(y, obstacles.cy, out=dy)
            np.multiply(dx, dx, out=d2)
            np.multiply(dy, dy, out=self._tmp)
            np.add(d2, self._tmp, out=d2)
            np.less(d2, self._reach_sq, out=self._mask)
            idx = pick = np.flatnonzero(self._mask)
        else:
            dx, dy = x - obstacles.cx[circles], y - obstacles.cy[circles]
            d2 = dx * dx + dy * dy
            pick = np.flatnonzero(d2 < self._reach_sq[circles])
            idx = circles[pick]
        clearance, nx, ny = circle_clearances(dx[pick], dy[pick], obstacles.grown[idx], d2[pick])
        moving = None if obstacles.moving is None else obstacles.moving[idx]
        if obstacles.x1.size and (isinstance(walls, slice) or walls.size):
            wall_clearance, wall_nx, wall_ny = obstacles.wall_clearances(x, y, walls)
            if obstacles.wall_group is not None:  # (S4p): one term per group, at its nearest segment
                pick = nearest_of_each(wall_clearance, obstacles.wall_group[walls])
                wall_clearance, wall_nx, wall_ny = wall_clearance[pick], wall_nx[pick], wall_ny[pick]
            clearance = np.concatenate([clearance, wall_clearance])
            nx, ny = np.concatenate([nx, wall_nx]), np.concatenate([ny, wall_ny])
            if moving is not None:
                moving = np.concatenate([moving, np.zeros(len(wall_nx), dtype=bool)])
        d = np.maximum(clearance, self.min_clearance_m)
        inside = d < self.q_star_m
        return d[inside], nx[inside], ny[inside], None if moving is None else moving[inside]


class ApfPlanner:
    """The potential field over a set of circles, and the point-mass step to a desired pose.

    With ``scan_blend_s`` (the smooth profile) a new obstacle layer from a scan takes over from the last one
    linearly over that long (S6): the repulsion is the blend of both sets' at the robot's position, so it
    changes continuously between the scan's 5 Hz steps instead of jumping at each.
    """

    def __init__(self, config: ApfConfig | None = None) -> None:
        self.config = config or ApfConfig()
        self.goal: Goal | None = None
        self._static = Obstacles.none(self.config.robot_radius_m)
        self._layer_changed = False  # set by scan_circles: the next obstacles are a scan's new layer (S6)
        self._blend = 1.0  # (S6) how far into its scan period this step is, 0..1
        self._layers: list[FieldTerms] = []  # (S6) the last scan's layer and the one before it
        self._scan_layer = False  # the obstacles now are a scan's layer
        self.set_obstacles(self._static)
        self._stall = StallDetector(
            self.config.stall_window_s, self.config.stall_progress_m, self.config.goal_tolerance_m
        )
        self._stamps = StampOrder(strict=True)
        self._answers: AnswerCache[DesiredPose] = AnswerCache()
        self.route = RouteGuide(self.config.route, self.config.robot_radius_m) if self.config.routes else None
        self._route_version = -1  # the route the stall detector measures progress along
        self._published_version = -1  # the route last handed out by take_route_plan
        self._neighbours = np.empty((0, 5))
        #: (T0)–(T5): the tracked movers (with routes: their grid tells what moves).
        self.movers = MoverTracks(self.config.tracking) if self.config.track_movers and self.route else None
        self._stamp_now = 0.0  # the step's stamp, for (T5)

    # -- world ---------------------------------------------------------------
    def set_obstacles(self, obstacles: Obstacles) -> None:
        """The obstacles the field repels from (O2); a new scan's layer (S6) fades in over ``scan_blend_s``."""
        cfg = self.config
        self._terms = FieldTerms(obstacles, cfg.q_star_m, cfg.min_clearance_m)
        if cfg.scan_blend_s and self._layer_changed and self._scan_layer:  # the first scan's has nothing to fade
            self._layers = [*self._layers[-1:], self._terms]
        else:
            self._layers = [self._terms]
        self._scan_layer = self._layer_changed
        self._fade_since: float | None = None
        self._layer_changed = False
        self.obstacles = obstacles

    def neighbour_reach_m(self, scan_reach_m: float) -> float:
        """How far beyond its own radius another robot can lie from this one's centre and still count at a
        step: (F1)-(F3) push within q_n + r_b, and the returns on a body are left out of a scan reaching
        ``scan_reach_m`` from the centre of a pose up to :data:`SCAN_POSE_SLACK_M` from this one."""
        cfg = self.config
        scan = scan_reach_m + ROBOT_RETURN_M + SCAN_POSE_SLACK_M if scan_reach_m > 0.0 else 0.0
        return max(cfg.neighbour_q_star_m + cfg.robot_radius_m, scan)

    def set_neighbours(self, neighbours: np.ndarray) -> None:
        """The other robots of a fleet as (x, y, vx, vy, radius) rows, at the time of the next :meth:`step`."""
        self._neighbours = np.asarray(neighbours, dtype=float).reshape(-1, 5)

    def set_map(self, obstacle_map: ObstacleMap, learn_from_scans: bool = False) -> None:
        """The static layer: the goal's overlap is judged on it, and routes are planned on its grid
        (``learn_from_scans``, the layered source: the scans add what the map does not list)."""
        self._static = Obstacles.of_map(obstacle_map, self.config.robot_radius_m)
        if self.route is not None:
            self.route.set_map(obstacle_map, learn_from_scans=learn_from_scans)
            if self.goal is not None:
                self.route.set_goal(self.goal.x, self.goal.y, self._static.overlap_at(self.goal.x, self.goal.y))

    def set_obstacle_map(self, obstacle_map: ObstacleMap) -> None:
        """The map alone: its static layer is all the field sees."""
        self.set_map(obstacle_map)
        self.set_obstacles(self._static)

    def set_area(self, workspace: Workspace | None, odom: Odometry | None = None) -> None:
        """The area routes are planned over until a map gives its own: ``workspace`` (the scenario's), or
        without one the box round the robot at ``odom`` and the goal (the scan alone, nothing known)."""
        if self.route is None or self.route.grid is not None:
            return
        if workspace is None and odom is not None and self.goal is not None:
            workspace = window_around(odom.x, odom.y, self.goal.x, self.goal.y)
        if workspace is not None:
            self.route.set_window(workspace)

    def scan_circles(self, placed: PlacedScan) -> Layer:
        """The obstacle layer of one placed scan: its representatives (S4); the route's grid learns the scan,
        and what the grid has not seen standing still (a mover) is kept ``moving_margin_m`` further off.
        A scan that shows the world near the robot changed (S5) restarts the stall window. In a fleet, the
        returns on another robot's body (its radius + ``ROBOT_RETURN_M``) are left out of both: the robots
        see each other through their odometry ((F1)–(F3)), and a robot is no part of the map."""
        xs, ys = placed.rep_xs, placed.rep_ys
        robots = None
        keep = np.ones(len(xs), dtype=bool)
        if self._neighbours.size:  # a fleet's other robots push by (F1)-(F3): their returns are theirs
            robots = np.column_stack([self._neighbours[:, :2], self._neighbours[:, 4] + ROBOT_RETURN_M])
            keep = ~inside_circles(xs, ys, robots)
        moving = np.zeros(len(xs), dtype=bool)
        walking = None
        if self.movers is not None:  # (T0)-(T4), on the grid as the scans before this one left it
            self._track(placed, robots)
            # What moves, or may (a track not yet confirmed), is no part of the map (a crowd is not a wall).
            walking = self.movers.unmapped_discs()
        if self.route is not None:
            unmapped = robots if walking is None else walking if robots is None else np.vstack([robots, walking])
            self.route.add_scan(placed.prepared.scan, placed.pose, unmapped)
            moving = self.route.moving_at(xs, ys)
        if self.movers is not None:  # a mover a track follows pushes by (T5), not as a circle
            moving &= ~self.movers.explains(xs, ys, placed.stamp)
        if placed.changed:  # (S5): what is near moved; a standstill now is waiting, not a local minimum
            self._stall.restart_window(placed.stamp)
        self._layer_changed = True
        if not self.config.scan_pieces:
            xs, ys, moving = xs[keep], ys[keep], moving[keep]
            radii = np.where(moving, self.config.moving_margin_m, 0.0)
            return Layer(xs, ys, radii, moving if self.route is not None else None)
        # (S4p): what stands still as its pieces' polylines; a mover stays a circle at its nearest return.
        circles = keep & moving
        tracked = self.movers.explains(xs, ys, placed.stamp) if self.movers is not None else np.zeros(len(xs), bool)
        segments, groups = piece_segments(*placed.pieces_world(), keep & ~moving & ~tracked)
        radii = np.full(int(circles.sum()), self.config.moving_margin_m)
        return Layer(xs[circles], ys[circles], radii, np.ones(len(radii), dtype=bool), segments, groups)

    def _track(self, placed: PlacedScan, robots: np.ndarray | None) -> None:
        """(T0)–(T4) on the scan's moving returns out to the tracking range (a fleet's robots left out)."""
        scan, pose = placed.prepared.scan, placed.pose
        xs, ys, beam = scan_points(scan, pose.x, pose.y, pose.theta, self.config.tracking.range_m)
        moving = self.route.moving_at(xs, ys)  # type: ignore[union-attr]
        if robots is not None:
            moving &= ~inside_circles(xs, ys, robots)
        self.movers.observe(placed.stamp, Returns(xs, ys, beam, len(scan.ranges_m), moving, sensor_at(scan, pose)))  # type: ignore[union-attr]

    def set_goal(self, goal: Goal | None) -> None:
        """Drive to ``goal`` (None: no goal; odometry is left unanswered until one comes)."""
        if goal is None:
            self.goal = None
            self._answers.clear()
            return
        if self.goal != goal:
            self.goal = goal
            self._stall = StallDetector(self.config.stall_window_s, self.config.stall_progress_m, goal.tolerance_m)
            self._answers.clear()
            if self.route is not None:
                self.route.set_goal(goal.x, goal.y, self._static.overlap_at(goal.x, goal.y))

    # -- field ---------------------------------------------------------------
    def _goal_factor(self, rho: float) -> tuple[float, float]:
        """(f(ρ), f′(ρ)) of (A4); (1, 0) when the remedy is off."""
        cfg = self.config
        if not cfg.goal_factor:
            return 1.0, 0.0
        return goal_factor(rho, cfg.goal_factor_n, cfg.goal_factor_rho_ref_m)

    def potential(self, x: float, y: float) -> float:
        """U(p) = U_att + f(ρ) Σ_i ½ k_rep (1/d_i − 1/q*)² (the field (A2)–(A4) is −∇U), U_att of (A2)/(A2c)."""
        cfg = self.config
        gx, gy = self._goal_xy()
        rho = math.hypot(x - gx, y - gy)
        d, _, _, _ = self._terms.in_reach(x, y)
        u_rep = 0.5 * cfg.k_rep * float(np.sum((1.0 / d - 1.0 / cfg.q_star_m) ** 2))
        rc = cfg.conic_radius_m
        u_att = 0.5 * cfg.k_att * rho * rho if rc is None or rho <= rc else cfg.k_att * rc * (rho - 0.5 * rc)  # (A2c)
        return u_att + self._goal_factor(rho)[0] * u_rep

    def forces(self, x: float, y: float, attractor: Attractor | None = None) -> Forces:
        """The field at (x, y): (A2) attractive, (A3)–(A5) repulsive, and their sum.

        ``attractor``: pull towards it instead of the goal; a sub-goal pulls by (A2s), and the
        Ge–Cui factor (A4), which lets the body reach a goal near an obstacle, is left out for it.
        """
        cfg = self.config
        gx, gy = self._goal_xy() if attractor is None else (attractor.x, attractor.y)
        subgoal = attractor is not None and attractor.is_subgoal
        ex, ey = x - gx, y - gy
        rho = math.hypot(ex, ey)
        if cfg.conic_radius_m is None:
            f_att = attractive_force(ex, ey, cfg.k_att)
        elif subgoal and rho > 0.0:
            f_att = subgoal_pull(ex, ey, cfg.k_att, cfg.conic_radius_m)
        else:
            f_att = conic_attractive_force(ex, ey, cfg.k_att, cfg.conic_radius_m)
        if len(self._layers) < 2 or self._blend >= 1.0:
            rep_x, rep_y = self._repulsion(self._terms.in_reach(x, y), ex, ey, subgoal, f_att)
        else:  # (S6): what stands still blends from the last scan's layer to this one's; what moves is this one's
            older, newer = self._layers[0].in_reach(x, y), self._layers[1].in_reach(x, y)
            rep_x = rep_y = 0.0
            if newer[3] is not None and newer[3].any():
                rep_x, rep_y = self._repulsion(_part(newer, True), ex, ey, subgoal, f_att)
            w = self._blend
            for weight, near in ((1.0 - w, older), (w, newer)):
                part_x, part_y = self._repulsion(_part(near, False), ex, ey, subgoal, f_att)
                rep_x, rep_y = rep_x + weight * part_x, rep_y + weight * part_y
        if self.movers is not None and len(self.movers.rows):
            track_x, track_y = self._repulsion(self._tracked_terms(x, y, f_att), ex, ey, subgoal, f_att)
            rep_x, rep_y = rep_x + track_x, rep_y + track_y
        return Forces(attractive=f_att, repulsive=(rep_x, rep_y), net=(f_att[0] + rep_x, f_att[1] + rep_y))

    def _repulsion(
        self, near: InReach, ex: float, ey: float, subgoal: bool, f_att: tuple[float, float]
    ) -> tuple[float, float]:
        """(A3)–(A5), and (A8) towards a sub-goal, of the terms in reach (:meth:`FieldTerms.in_reach`);
        e = p − attractor."""
        cfg = self.config
        d, nx, ny, moving = near
        if not d.size:
            return 0.0, 0.0
        rho = math.hypot(ex, ey)
        f, f_prime = (1.0, 0.0) if subgoal else self._goal_factor(rho)
        mag, slack = repulsive_magnitudes(d, cfg.k_rep, cfg.q_star_m, f)
        rep_x = float(np.dot(mag, nx))
        rep_y = float(np.dot(mag, ny))
        if f_prime and rho > 0.0:
            pull = goal_factor_pull(slack, f_prime, rho, cfg.k_rep)
            rep_x -= pull * ex
            rep_y -= pull * ey
        if cfg.vortex_gain:
            ahead_only = cfg.vortex_ahead_only and (True if moving is None else ~moving)
            vortex_x, vortex_y = vortex_force(mag, nx, ny, ex, ey, cfg.vortex_gain, ahead_only)
            rep_x += vortex_x
            rep_y += vortex_y
        if subgoal and cfg.route_hold is not None:
            rep_x, rep_y = self._held(rep_x, rep_y, f_att, mag, nx, ny, moving, ex, ey)
        return rep_x, rep_y

    def _tracked_terms(self, x: float, y: float, f_att: tuple[float, float]) -> InReach:
        """(A1) of the tracks by (T5) for the robot at (x, y) going the pull's way at the cruising speed (what
        it means to do, not what it does: braking for a mover must not make the mover look closer)."""
        pull = math.hypot(*f_att)
        cruise = self.config.tracking.cruise_mps / pull if pull > 1e-9 else 0.0
        stamp, vx, vy = self._stamp_now, cruise * f_att[0], cruise * f_att[1]
        clearance, nx, ny = self.movers.clearances(stamp, x, y, vx, vy)  # type: ignore[union-attr]
        d = np.maximum(clearance - self.config.robot_radius_m, self.config.tracking.floor_m)
        inside = d < self.config.q_star_m
        return d[inside], nx[inside], ny[inside], np.ones(int(inside.sum()), dtype=bool)

    def _blend_at(self, stamp: float, tau: float) -> float:
        """(S6): the new layer's weight at ``stamp``: one period's worth at its first step, 1 after ``scan_blend_s``."""
        if len(self._layers) < 2:
            return 1.0
        if self._fade_since is None or stamp < self._fade_since:
            self._fade_since = stamp - tau
        return min(1.0, (stamp - self._fade_since) / self.config.scan_blend_s)  # type: ignore[operator]

    def _held(
        self,
        rep_x: float,
        rep_y: float,
        f_att: tuple[float, float],
        mag: np.ndarray,
        nx: np.ndarray,
        ny: np.ndarray,
        moving: np.ndarray | None,
        ex: float,
        ey: float,
    ) -> tuple[float, float]:
        """(A8) on what the route knows: the push of what moves ((A3) + (A5) of the moving terms) is
        left whole, since the route was planned without it."""
        cfg = self.config
        if moving is None or not moving.any():
            return route_hold(rep_x, rep_y, f_att[0], f_att[1], cfg.route_hold)  # type: ignore[arg-type]
        m_mag, m_nx, m_ny = mag[moving], nx[moving], ny[moving]
        move_x, move_y = float(np.dot(m_mag, m_nx)), float(np.dot(m_mag, m_ny))
        if cfg.vortex_gain:
            vortex_x, vortex_y = vortex_force(m_mag, m_nx, m_ny, ex, ey, cfg.vortex_gain)
            move_x, move_y = move_x + vortex_x, move_y + vortex_y
        held_x, held_y = route_hold(rep_x - move_x, rep_y - move_y, f_att[0], f_att[1], cfg.route_hold)  # type: ignore[arg-type]
        return held_x + move_x, held_y + move_y

    def _goal_xy(self) -> tuple[float, float]:
        if self.goal is None:
            raise RuntimeError("ApfPlanner has no goal yet: call set_goal first")
        return self.goal.x, self.goal.y

    # -- step ----------------------------------------------------------------
    def step(self, odom: Odometry) -> DesiredPose:
        """The desired pose answering ``odom`` (A6, A7); a repeated stamp gets the same answer.

        Answering a re-sent odometry from the cache keeps lockstep runs deterministic
        (the sim re-sends odom k when its answer is late). A stamp older than the last
        one is refused (:class:`InvalidMessageError`), except 0: a restarted sim.
        """
        cached = self._answers.get(odom.stamp)
        if cached is not None:
            return cached
        previous = self._stamps.newest
        if self._stamps.observe(odom.stamp):  # sim time starts again at 0: a new episode
            self._new_episode()
            previous = None
        cfg = self.config
        tau = period_from_stamps(previous, odom.stamp, cfg.nominal_period_s, cfg.max_period_factor)
        self._blend = self._blend_at(odom.stamp, tau)
        self._stamp_now = odom.stamp
        gx, gy = self._goal_xy()
        goal_distance = math.hypot(odom.x - gx, odom.y - gy)
        attractor = progress = None
        if self.route is not None:
            attractor = self.route.attractor(odom.x, odom.y, odom.stamp, self._stall.stalled)
            progress = attractor.distance_to_go_m
            if self.route.version != self._route_version:  # a new route: progress is measured along it afresh
                self._route_version = self.route.version
                self._stall.reset()
        forces = self._with_neighbours(self.forces(odom.x, odom.y, attractor), odom)
        fx, fy = forces.net
        stalled = cfg.stall_detection and self._stall.update(
            odom.stamp, goal_distance if progress is None else progress
        )
        if stalled and self.route is not None and self.route.bypass(odom.x, odom.y):
            self._stall.reset()  # (P8): a wider way round; progress is measured along it afresh
            self._route_version = self.route.version
            stalled = False
        unreachable = self.route is not None and self.route.mode == "unreachable"
        if stalled or unreachable or math.hypot(fx, fy) < 1e-12:
            x_des, y_des, theta_des = odom.x, odom.y, odom.theta
        else:
            x_des, y_des = point_mass_step(odom.x, odom.y, abs(odom.v), fx, fy, cfg.mass_kg, tau, cfg.v_cap_mps)
            theta_des = desired_heading(fx, fy)
        return self._answers.put(
            DesiredPose(
                stamp=odom.stamp,
                x=x_des,
                y=y_des,
                theta=theta_des,
                f_att_x=forces.attractive[0],
                f_att_y=forces.attractive[1],
                f_rep_x=forces.repulsive[0],
                f_rep_y=forces.repulsive[1],
                f_x=fx,
                f_y=fy,
                goal_distance_m=goal_distance,
                stalled=stalled,
                **self._route_fields(attractor),
            )
        )

    def _new_episode(self) -> None:
        self._stall.reset()
        if self.route is not None:
            self.route.reset()
        if self.movers is not None:
            self.movers.reset()

    def _with_neighbours(self, forces: Forces, odom: Odometry) -> Forces:
        """The field plus (F1)–(F3) from the other robots; a neighbour moving within reach restarts the
        stall window (waiting for traffic is not a local minimum)."""
        near = self._neighbours
        if not near.size:
            return forces
        cfg = self.config
        dx, dy = odom.x - near[:, 0], odom.y - near[:, 1]
        reach = cfg.neighbour_q_star_m + cfg.robot_radius_m + near[:, 4]
        near = near[dx * dx + dy * dy < reach * reach]  # only those within q_n push (and count as traffic)
        if not near.size:
            return forces
        ax, ay = forces.attractive
        pull = math.hypot(ax, ay)
        hx, hy = (ax / pull, ay / pull) if pull > 1e-9 else (math.cos(odom.theta), math.sin(odom.theta))
        nx, ny, _ = neighbour_forces(
            odom.x,
            odom.y,
            hx,
            hy,
            near,
            cfg.robot_radius_m,
            cfg.neighbour_k_rep,
            cfg.neighbour_q_star_m,
            cfg.neighbour_side_gain,
            cfg.min_clearance_m,
        )
        if np.any(np.hypot(near[:, 2], near[:, 3]) > cfg.neighbour_moving_mps):  # all of them are within q_n
            self._stall.restart_window(odom.stamp)
        # (A4) for robots too: the others' push fades within ρ_ref of the goal, so a robot can come to
        # rest on its goal beside a neighbour parked on its own (not at a sub-goal: only the goal).
        gx, gy = self._goal_xy()
        factor, _ = self._goal_factor(math.hypot(odom.x - gx, odom.y - gy))
        nx, ny = factor * nx, factor * ny
        rep = (forces.repulsive[0] + nx, forces.repulsive[1] + ny)
        return Forces(forces.attractive, rep, (forces.net[0] + nx, forces.net[1] + ny))

    def take_route_plan(self, stamp: float) -> RoutePlan | None:
        """The route as a message when it changed since the last call (None otherwise, and without routes):
        what a shell puts on ``<ns>/route``."""
        guide = self.route
        if guide is None or guide.version == self._published_version:
            return None
        self._published_version = guide.version
        route = guide.route
        if route is None:
            return RoutePlan(stamp=stamp, version=guide.version, mode=guide.mode, detail=guide.detail)
        return RoutePlan(
            stamp=stamp,
            version=guide.version,
            mode=guide.mode,
            xs=route.xs.tolist(),
            ys=route.ys.tolist(),
            length_m=route.length_m,
            bottleneck_m=route.bottleneck_m,
            detail=guide.detail,
        )

    def _route_fields(self, attractor: Attractor | None) -> dict:
        """The route's part of a desired pose (nothing without routes: the paper profile's poses are unchanged)."""
        route = self.route
        if route is None or attractor is None:
            return {}
        fields: dict = {"route_mode": route.mode, "route_version": route.version}
        if attractor.is_subgoal:
            fields.update(subgoal_x=attractor.x, subgoal_y=attractor.y)
        if route.mode == "unreachable":
            fields.update(unreachable=True, detail=route.detail)
        return fields


def scan_reach_m(config: ApfConfig, scan_period_s: float = 0.2) -> float:
    """How far off a return can matter: farther from the body's centre than q* + r_b + 2 v_cap · scan period
    it cannot exert a force before the next scan arrives, so it is not kept."""
    return config.q_star_m + config.robot_radius_m + 2.0 * config.v_cap_mps * scan_period_s


def planner_feed(planner: ApfPlanner, source: ObstacleSource, zones: Zones | None = None) -> ObstacleFeed:
    """The planner's obstacles from ``source``: the field repels from the merged layers (O2); with the map,
    routes are planned on its grid (layered: the scans add what the map does not list). Keep-out zones'
    edges are walls whatever the source; with routes the map's workspace edges are walls too (the sim's
    bounds, the route grid's border: a route along them is not pushed across; the paper's field has none)."""
    return ObstacleFeed(
        source,
        planner.config.robot_radius_m,
        planner.set_obstacles,
        scan_reach_m=scan_reach_m(planner.config),
        scan_circles=planner.scan_circles,
        on_map=planner.set_map,
        keepout_walls=zones.keepout_walls() if zones and zones.keepout else None,
        bounds_are_walls=planner.route is not None,
    )


class Planning:
    """Everything the planner does with its inputs, for the shell and the in-process loop alike.

    The obstacle feed takes maps and scans; an odometry is answered (a desired pose, and the route
    when it changed) once the feed has its world and a goal is known, else left unanswered (None).
    ``neighbours``: a fleet's other robots at an odometry's time ((F1)–(F3)); ``zones``: the scenario's
    keep-out zones, walls for the field and the routes.
    """

    def __init__(
        self,
        planner: ApfPlanner,
        source: ObstacleSource,
        workspace: Workspace | None = None,
        neighbours: Neighbours | None = None,
        zones: Zones | None = None,
    ) -> None:
        self.planner = planner
        if zones is not None and zones.keepout and planner.route is not None:
            planner.route.keepout = zones.keepout_walls()  # before any grid: routes never cross them
        self.feed = planner_feed(planner, source, zones)
        self._neighbours = neighbours
        self._scan_reach_m = 0.0  # the farthest a scan's return has been able to lie from the body's centre
        planner.set_area(workspace)

    @property
    def ready(self) -> bool:
        return self.feed.ready and self.planner.goal is not None

    def on_map(self, obstacle_map: ObstacleMap) -> None:
        self.feed.on_map(obstacle_map)

    def on_scan(self, scan: LaserScan) -> None:
        self._scan_reach_m = max(self._scan_reach_m, scan.range_max_m + abs(scan.offset_x_m))
        self.feed.on_scan(scan)

    def on_goal(self, goal: Goal) -> None:
        """The navigator's target: drive to it, or (it holds still) plan nothing."""
        self.planner.set_goal(goal if goal.drives else None)

    def on_odom(self, odom: Odometry) -> tuple[DesiredPose, RoutePlan | None] | None:
        if not self.ready:
            return None
        if self._neighbours is not None:  # before the scan is placed: the robots' returns are theirs
            self.planner.set_neighbours(self._neighbours(odom, self.planner.neighbour_reach_m(self._scan_reach_m)))
        self.planner.set_area(None, odom)
        self.feed.on_odom(odom)
        desired = self.planner.step(odom)
        return desired, self.planner.take_route_plan(odom.stamp)

    def take_tracks(self) -> Tracks | None:
        """The tracked movers of the scan the last odometry placed, once (None: no new scan, or no tracking):
        what a shell puts on ``<ns>/tracks``, before the desired pose."""
        return None if self.planner.movers is None else self.planner.movers.take()


class PlannerSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The planner's flags (:mod:`apfnav.common.settings`): its profile, the remedies' switches and the main
    gains (None: the profile's); the rest of :class:`ApfConfig` is the profile's."""

    profile: Annotated[Profile, msgspec.Meta(description="smooth or paper")] = DEFAULT_PROFILE
    goal_factor: Annotated[bool, msgspec.Meta(description="turn the Ge-Cui goal-distance factor (A4) off")] = True
    vortex: Annotated[bool, msgspec.Meta(description="turn the goal-side vortex (A5) off")] = True
    stall_detection: Annotated[bool, msgspec.Meta(description="never report a stall")] = True
    k_att: Annotated[Positive | None, msgspec.Meta(description="attraction gain (smooth 20, paper 20)")] = None
    k_rep: Annotated[Positive | None, msgspec.Meta(description="repulsion gain (smooth 0.3, paper 0.2)")] = None
    q_star_m: Annotated[
        Positive | None,
        msgspec.Meta(
            description="influence distance of the obstacles, m (smooth 0.6, paper 0.5)",
            extra={"aliases": ["--q-star"]},
        ),
    ] = None

    def apf_config(self, robot_radius_m: float, goal_tolerance_m: float) -> ApfConfig:
        base = smooth_apf_config() if self.profile == "smooth" else ApfConfig()
        return msgspec.structs.replace(
            base,
            k_att=base.k_att if self.k_att is None else self.k_att,
            k_rep=base.k_rep if self.k_rep is None else self.k_rep,
            q_star_m=base.q_star_m if self.q_star_m is None else self.q_star_m,
            robot_radius_m=robot_radius_m,
            goal_tolerance_m=goal_tolerance_m,
            goal_factor=self.goal_factor,
            vortex_gain=base.vortex_gain if self.vortex else 0.0,
            stall_detection=self.stall_detection,
        )

    def planner(self, robot_radius_m: float, goal_tolerance_m: float) -> ApfPlanner:
        return ApfPlanner(self.apf_config(robot_radius_m, goal_tolerance_m))
