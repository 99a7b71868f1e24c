"""Where the robot is on the map when its odometry drifts: a scan matched to the map, and the map→odom
correction that follows (the pure core of issue 23's fourth part; no I/O, no clock).

(Z1) Scan-to-map matching: the returns q_k of a scan in the body frame (the sensor's offset included),
     placed with a pose p = (x, y, θ), lie at w_k(p) = (x, y) + R(θ) q_k. Their distance to the map is
     e_k(p) = min(min_i |‖w_k − c_i‖ − r_i|, min_j dist(w_k, s_j)) over its circles and its segments
     (walls and the workspace's sides). The pose is the one minimising Σ ρ(e_k(p)) from the prior
     (odometry carried by the last correction), ρ the soft-L1 loss of scale 5 cm
     (``scipy.optimize.least_squares``), so what the map does not list (a mover, an unmapped box)
     pulls no more than linearly. A match is taken when at least half the returns lie within 5 cm of
     the map and it moves the pose by less than 0.5 m and 0.3 rad: otherwise the prior stands.
(Z2) The correction: T = p_map ∘ p_odom⁻¹, the map→odom transform (as ROS's ``map → odom``); the robot's
     pose on the map at any later odometry o is T ∘ o until the next match.

:class:`LocalizedOdometry` turns each odometry into the robot's pose on the map (``<ns>/map_pose``, an
Odometry in the map frame: its pose is T ∘ o, its v and ω the odometry's): the planner, the controller
and the navigator take that instead of ``<ns>/odom``, so everything they do is in the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .episode import AnswerCache, StampOrder
from .geometry import segment_clearances, wrap_angle
from .messages import LaserScan, ObstacleMap, Odometry
from .obstacles import map_segments


@dataclass(frozen=True)
class LocalizerConfig:
    #: (Z1) the soft-L1 loss's scale, and a return within it of the map is an inlier, m.
    inlier_m: float = 0.05
    #: (Z1) a match with fewer inliers than this share of the returns is not taken.
    min_inlier_share: float = 0.5
    #: (Z1) a match that moves the prior further than these is not taken (a wrong local minimum).
    max_jump_m: float = 0.5
    max_jump_rad: float = 0.3
    #: Returns farther than this are left out, m (noise grows with range; the LDS-01 is rated to 3.5 m).
    max_range_m: float = 3.5
    #: At most this many returns per match (every k-th), for a bounded cost.
    max_points: int = 180


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a ∘ b: the pose b expressed in a's frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])


def inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """a⁻¹, so that a ∘ a⁻¹ is the identity."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return -(c * a[0] + s * a[1]), s * a[0] - c * a[1], wrap_angle(-a[2])


def body_returns(scan: LaserScan, max_range_m: float, max_points: int) -> np.ndarray:
    """The scan's finite returns within ``max_range_m`` in the body frame, as (n, 2) (every k-th, at most
    ``max_points``)."""
    ranges = np.asarray(scan.ranges_m, dtype=float)
    beam = np.flatnonzero(np.isfinite(ranges) & (ranges >= scan.range_min_m) & (ranges <= max_range_m))
    beam = beam[:: max(1, math.ceil(len(beam) / max_points))]
    angles = scan.angle_min_rad + beam * scan.angle_increment_rad
    r = ranges[beam]
    return np.column_stack([scan.offset_x_m + r * np.cos(angles), r * np.sin(angles)])


class MapSurfaces:
    """The map's circles and segments (walls and the workspace's four sides), for (Z1)'s distances."""

    def __init__(self, obstacle_map: ObstacleMap) -> None:
        self.segments = map_segments(obstacle_map)
        self.circles = np.column_stack([obstacle_map.xs, obstacle_map.ys, obstacle_map.radii]).reshape(-1, 3)

    def distances(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """(Z1)'s e_k: each point's distance to the nearest surface."""
        s = self.segments
        d, _, _ = segment_clearances(xs[:, None], ys[:, None], s[:, 0], s[:, 1], s[:, 2], s[:, 3], 0.0)
        nearest = d.min(axis=1)
        if len(self.circles):
            c = self.circles
            to_circle = np.abs(np.hypot(xs[:, None] - c[:, 0], ys[:, None] - c[:, 1]) - c[:, 2])
            nearest = np.minimum(nearest, to_circle.min(axis=1))
        return nearest


@dataclass(frozen=True)
class Match:
    """(Z1)'s answer: the pose on the map, the share of returns within ``inlier_m`` of it, and whether taken."""

    x: float
    y: float
    theta: float
    inlier_share: float
    taken: bool


def match_scan(
    surfaces: MapSurfaces, points: np.ndarray, prior: tuple[float, float, float], config: LocalizerConfig
) -> Match:
    """(Z1): the pose near ``prior`` that lays the body-frame ``points`` best on the map."""
    from scipy.optimize import least_squares

    px, py = points[:, 0], points[:, 1]

    def residuals(p: np.ndarray) -> np.ndarray:
        c, s = math.cos(p[2]), math.sin(p[2])
        return surfaces.distances(p[0] + c * px - s * py, p[1] + s * px + c * py)

    if len(points) < 3:
        return Match(*prior, inlier_share=0.0, taken=False)
    found = least_squares(
        residuals, np.array(prior), loss="soft_l1", f_scale=config.inlier_m, x_scale=np.array([0.1, 0.1, 0.05])
    )
    x, y, theta = (float(v) for v in found.x)
    share = float(np.mean(residuals(found.x) < config.inlier_m))
    jump = math.hypot(x - prior[0], y - prior[1])
    turn = abs(wrap_angle(theta - prior[2]))
    taken = share >= config.min_inlier_share and jump <= config.max_jump_m and turn <= config.max_jump_rad
    return Match(x, y, wrap_angle(theta), share, taken)


class Localizer:
    """(Z1)/(Z2) over a run: each scan (with the odometry of its stamp) refines the map→odom correction."""

    def __init__(self, obstacle_map: ObstacleMap, config: LocalizerConfig | None = None) -> None:
        self.config = config or LocalizerConfig()
        self.surfaces = MapSurfaces(obstacle_map)
        #: (Z2) T, map → odom: the identity until a match says otherwise (odometry starts on the map's start).
        self.correction: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.last: Match | None = None

    def on_scan(self, scan: LaserScan, odom: Odometry) -> Match:
        """Match ``scan`` taken at ``odom`` (its stamp's), and take the correction when the match is good."""
        cfg = self.config
        pose = (odom.x, odom.y, odom.theta)
        prior = compose(self.correction, pose)
        found = match_scan(self.surfaces, body_returns(scan, cfg.max_range_m, cfg.max_points), prior, cfg)
        if found.taken:
            self.correction = compose((found.x, found.y, found.theta), inverse(pose))
        self.last = found
        return found

    def on_map(self, odom: Odometry) -> tuple[float, float, float]:
        """(Z2): the pose on the map of ``odom``."""
        return compose(self.correction, (odom.x, odom.y, odom.theta))


class LocalizedOdometry:
    """(Z1)/(Z2) between ``<ns>/odom`` and ``<ns>/map_pose``: each odometry (its scan, published before it,
    matched first) becomes the pose on the map. Answers are cached by stamp (a lockstep sim re-sends an
    odometry whose answer is late: the same pose again); a stamp back to 0 is a new episode (the
    correction starts again at the identity). Without a map, the pose is the odometry's."""

    def __init__(self, config: LocalizerConfig | None = None) -> None:
        self.config = config or LocalizerConfig()
        self.localizer: Localizer | None = None
        self._map: ObstacleMap | None = None
        self._scans: dict[float, LaserScan] = {}
        self._stamps = StampOrder()
        self._answers: AnswerCache[Odometry] = AnswerCache()

    def on_map(self, obstacle_map: ObstacleMap) -> None:
        if obstacle_map != self._map:
            self._map = obstacle_map
            self.localizer = Localizer(obstacle_map, self.config)

    def on_scan(self, scan: LaserScan) -> None:
        self._scans[scan.stamp] = scan
        while len(self._scans) > 4:  # its odometry follows at once; a few are plenty
            del self._scans[min(self._scans)]

    def on_odom(self, odom: Odometry) -> Odometry:
        if self._stamps.observe(odom.stamp):  # a new episode: the correction starts again
            self._answers.clear()
            self.localizer = None if self._map is None else Localizer(self._map, self.config)
        cached = self._answers.get(odom.stamp)
        if cached is not None:
            return cached
        localizer = self.localizer
        if localizer is None:
            return self._answers.put(odom)
        scan = self._scans.pop(odom.stamp, None)
        if scan is not None:
            localizer.on_scan(scan, odom)
        x, y, theta = localizer.on_map(odom)
        return self._answers.put(Odometry(stamp=odom.stamp, x=x, y=y, theta=theta, v=odom.v, omega=odom.omega))
