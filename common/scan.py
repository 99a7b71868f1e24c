"""From a lidar scan to obstacles in the world: what the planner and the collision monitor use in scan mode.

(S1) A scan is placed in the world with the pose of the odometry it was taken
     from (same stamp): return k lies at o + r_k (cos(θ + a_k), sin(θ + a_k)), o the
     sensor (offset_x ahead of the body's centre). +inf (no return) is dropped; −inf
     (nearer than range_min) is kept at range_min: something is there, at most that near.
(S2) Only returns within ``reach_m`` of the body's centre are kept: farther ones can
     exert no force (the field acts inside q* of the body's surface).
(S3) The kept returns are split into objects where consecutive beams are not
     neighbours or their points lie more than ``gap_m`` apart; an object is split
     again where its distance from the robot falls by more than ``prominence_m``
     after rising (a corner between two faces, or two objects touching).
(S4) Each piece is represented by its return nearest to the robot, as a point
     obstacle of radius 0. For a convex obstacle that point is (up to the 1° beam
     spacing and the noise) the point of its surface nearest the body, so its
     clearance and normal are the map's (G1)/(G2): one term per object, however
     many beams see it — a pillar seen by 30 beams pushes like the pillar from the map.
(S4p) The smooth profile keeps each piece whole as well: its returns in beam order as a polyline, one
     term per piece at the polyline's point nearest the robot *now*. Between scans the robot moves; the
     nearest point of a fixed polyline slides with it, where the scan-time representative would stay
     behind and swing its normal by up to atan(5 cm / d) until the next scan snaps it back.
(S5) The world changed near the robot when at least ``CHANGED_POINTS`` kept returns lie
     more than ``CHANGED_M`` from every return of the scan two before (0.4 s at 5 Hz: a
     mover at 0.2 m/s has moved 8 cm; a static surface's returns differ by the noise,
     √2 σ ≈ 1.4 cm). A local minimum is a property of a still field: the planner does
     not call a stall while the world it sees is moving. It is reported one scan late
     (with the next placed scan), so working it out stays off the odometry path.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np

from .episode import StampOrder
from .messages import LaserScan, Odometry

#: Points farther apart than this along the scan belong to different objects, m.
GAP_M = 0.15
#: A fall in distance larger than this after a rise starts a new face, m (5 σ of LDS-01's noise).
PROMINENCE_M = 0.05
#: (S5): a return this far from all returns of the scan two before is new or has moved, m.
CHANGED_M = 0.04
#: (S5): this many such returns mean the world near the robot changed.
CHANGED_POINTS = 5


#: (S5) looks for earlier returns on a grid of cells this big, CHANGED_M / _CELL_SPAN apart.
_CELL_SPAN = 2
_NEIGHBOURS = np.array(
    [(i, j) for i in range(-_CELL_SPAN, _CELL_SPAN + 1) for j in range(-_CELL_SPAN, _CELL_SPAN + 1)], dtype=np.int64
)


def _cell_keys(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    return (ix << 32) + iy  # cells of a few cm over ±10^7 m: both halves fit


def world_changed(xs: np.ndarray, ys: np.ndarray, before_xs: np.ndarray, before_ys: np.ndarray) -> bool:
    """(S5) for the kept returns (xs, ys) against those of an earlier scan.

    "Within CHANGED_M" is tested on a grid of CHANGED_M/2 cells (an earlier return in the 5 × 5 cells
    around a return's cell): one sort and one search, not a distance matrix.
    """
    if not len(xs):
        return False
    if not len(before_xs):
        return len(xs) >= CHANGED_POINTS
    cell = CHANGED_M / _CELL_SPAN
    known = _cell_keys(np.floor(before_xs / cell).astype(np.int64), np.floor(before_ys / cell).astype(np.int64))
    known = np.sort(known)
    ix, iy = np.floor(xs / cell).astype(np.int64), np.floor(ys / cell).astype(np.int64)
    wanted = _cell_keys(ix[:, None] + _NEIGHBOURS[:, 0], iy[:, None] + _NEIGHBOURS[:, 1]).ravel()
    found = known[np.minimum(np.searchsorted(known, wanted), len(known) - 1)] == wanted
    unmatched = ~found.reshape(len(xs), -1).any(axis=1)
    return int(np.count_nonzero(unmatched)) >= CHANGED_POINTS


def scan_points(
    scan: LaserScan, x: float, y: float, theta: float, within_m: float = np.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S1): (world x, world y, beam index) of the returns of ``scan`` taken at pose (x, y, θ).

    ``within_m`` drops, before any trigonometry, the returns that cannot lie that near the body's
    centre (range beyond ``within_m`` plus the sensor's offset).
    """
    ranges = np.asarray(scan.ranges_m, dtype=float)
    beam = np.flatnonzero((ranges <= within_m + abs(scan.offset_x_m)) & (ranges != np.inf))
    r = np.maximum(ranges[beam], scan.range_min_m)  # −inf: at most range_min away
    angles = theta + scan.angle_min_rad + beam * scan.angle_increment_rad
    ox, oy = x + scan.offset_x_m * np.cos(theta), y + scan.offset_x_m * np.sin(theta)
    return ox + r * np.cos(angles), oy + r * np.sin(angles), beam


def sensor_at(scan: LaserScan, pose: Odometry) -> tuple[float, float]:
    """Where the lidar sat when ``scan`` was taken at ``pose``: ``offset_x_m`` ahead of the body's centre."""
    return pose.x + scan.offset_x_m * math.cos(pose.theta), pose.y + scan.offset_x_m * math.sin(pose.theta)


def _piece_minima(d: np.ndarray, lo: int, hi: int, prominence_m: float, out: list[tuple[int, int, int]]) -> None:
    """(S3)/(S4) on d[lo:hi]: its nearest return and the piece it is nearest on, (i, start, end); then the same
    on what lies beyond a prominent fall."""
    if hi <= lo:
        return
    i = lo + int(np.argmin(d[lo:hi]))
    start, end = lo, hi
    right = d[i:hi]
    fall = np.flatnonzero(np.maximum.accumulate(right) - right > prominence_m)
    if fall.size:
        end = i + int(fall[0])
        _piece_minima(d, end, hi, prominence_m, out)
    left = d[lo : i + 1][::-1]
    fall = np.flatnonzero(np.maximum.accumulate(left) - left > prominence_m)
    if fall.size:
        start = i - int(fall[0]) + 1
        _piece_minima(d, lo, start, prominence_m, out)
    out.append((i, start, end))


def object_pieces(
    xs: np.ndarray,
    ys: np.ndarray,
    beam: np.ndarray,
    beams: int,
    x: float,
    y: float,
    gap_m: float = GAP_M,
    prominence_m: float = PROMINENCE_M,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S3)/(S4)/(S4p) for kept returns in beam order: (the nearest return of each piece, every piece's returns
    in beam order concatenated, where each piece starts in that), pieces in the order of their nearest return."""
    n = len(xs)
    if n == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, empty
    d = np.hypot(xs - x, ys - y)
    # Break after i when return i + 1 (cyclically) is not the next beam or lies too far from i.
    step = np.diff(beam, append=beam[0] + beams)
    apart = np.hypot(np.diff(xs, append=xs[0]), np.diff(ys, append=ys[0]))
    breaks = np.flatnonzero((step != 1) | (apart > gap_m))
    first = int(breaks[-1]) + 1 if breaks.size else 0  # start just after a break: no object wraps round
    order = np.concatenate([np.arange(first, n), np.arange(first)])
    bounds = sorted({0, n, *((breaks - first) % n + 1).tolist()})
    d = d[order]
    found: list[tuple[int, int, int]] = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        _piece_minima(d, lo, hi, prominence_m, found)
    found.sort()
    nearest = order[np.array([i for i, _, _ in found], dtype=np.int64)]
    points = order[np.concatenate([np.arange(start, end) for _, start, end in found])]
    starts = np.cumsum([0] + [end - start for _, start, end in found[:-1]]).astype(np.int64)
    return nearest, points, starts


#: (S5) compares against the returns of an earlier scan out to this much beyond the reach, m
#: (the robot moves between scans; a return entering the reach was there before).
WIDE_MARGIN_M = 0.5


@dataclass(frozen=True)
class PreparedScan:
    """(S1)–(S4) in the body frame (x ahead, y left, origin at the centre), done when the scan arrives.

    Object splitting depends only on the returns' positions relative to the body, so all of it is
    done before the pose is known; placing the scan in the world is then one rotation and shift.
    """

    stamp: float
    xs: np.ndarray
    ys: np.ndarray
    representatives: np.ndarray
    wide_xs: np.ndarray
    wide_ys: np.ndarray
    rep_xs: np.ndarray
    rep_ys: np.ndarray
    #: The scan itself (the route's grid takes every beam, not only those in reach).
    scan: LaserScan
    #: (S4p) every piece's returns (indices into xs, ys) in beam order, concatenated; where each piece starts.
    piece_points: np.ndarray
    piece_starts: np.ndarray


def prepare_scan(scan: LaserScan, reach_m: float) -> PreparedScan:
    """(S1)–(S4) of ``scan`` in the body frame: returns within ``reach_m`` and their representatives."""
    xs, ys, beam = scan_points(scan, 0.0, 0.0, 0.0, reach_m + WIDE_MARGIN_M)
    distance = np.hypot(xs, ys)
    wide = distance <= reach_m + WIDE_MARGIN_M
    keep = distance <= reach_m
    kept_xs, kept_ys = xs[keep], ys[keep]
    chosen, points, starts = object_pieces(kept_xs, kept_ys, beam[keep], len(scan.ranges_m), 0.0, 0.0)
    return PreparedScan(
        scan.stamp, kept_xs, kept_ys, chosen, xs[wide], ys[wide], kept_xs[chosen], kept_ys[chosen], scan, points, starts
    )


def _to_world(xs: np.ndarray, ys: np.ndarray, pose: Odometry) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    return pose.x + c * xs - s * ys, pose.y + s * xs + c * ys


class PlacedScan:
    """A prepared scan placed with the pose of its stamp; each set of world points is rotated on first use
    (the planner needs only the representatives, the monitor every kept return, (S5) the wide set)."""

    def __init__(self, prepared: PreparedScan, pose: Odometry, changed: bool = False) -> None:
        self.prepared = prepared
        self.pose = pose
        self.stamp = prepared.stamp
        #: (S5): something near the robot moved or appeared (reported one scan late, see ScanPlacer).
        self.changed = changed
        self._kept: tuple[np.ndarray, np.ndarray] | None = None
        self._representatives: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def xs(self) -> np.ndarray:
        return self._kept_world()[0]

    @property
    def ys(self) -> np.ndarray:
        return self._kept_world()[1]

    def _kept_world(self) -> tuple[np.ndarray, np.ndarray]:
        if self._kept is None:
            self._kept = _to_world(self.prepared.xs, self.prepared.ys, self.pose)
        return self._kept

    @property
    def rep_xs(self) -> np.ndarray:
        return self._representatives_world()[0]

    @property
    def rep_ys(self) -> np.ndarray:
        return self._representatives_world()[1]

    def _representatives_world(self) -> tuple[np.ndarray, np.ndarray]:
        if self._representatives is None:
            self._representatives = _to_world(self.prepared.rep_xs, self.prepared.rep_ys, self.pose)
        return self._representatives

    def pieces_world(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S4p): every piece's returns in the world, in beam order, concatenated, and where each starts."""
        xs, ys = self._kept_world()
        points = self.prepared.piece_points
        return xs[points], ys[points], self.prepared.piece_starts

    def wide_world(self) -> tuple[np.ndarray, np.ndarray]:
        """The returns out to the reach plus the margin, in the world."""
        return _to_world(self.prepared.wide_xs, self.prepared.wide_ys, self.pose)


def place_prepared(prepared: PreparedScan, pose: Odometry) -> PlacedScan:
    """A prepared scan in the world, with the pose of its stamp."""
    return PlacedScan(prepared, pose)


def place_scan(scan: LaserScan, pose: Odometry, reach_m: float) -> PlacedScan:
    """(S1)–(S4) for ``scan`` taken at ``pose``: the returns within ``reach_m`` and their representatives."""
    return place_prepared(prepare_scan(scan, reach_m), pose)


class ScanPlacer:
    """Pairs scans with the odometry of their stamp, and hands out each placed scan once.

    A scan is prepared ((S1)–(S4) in the body frame) when it arrives, and placed when an
    odometry *newer* than it arrives (its own pose is then in the buffer): whichever of a scan
    and its odometry arrives first, the scan taken at step k is used from step k + 1 on. That
    keeps lockstep runs deterministic without relying on the order of two keys, and costs one
    control period (20 ms) of latency on a 5 Hz sensor. What it does rely on is that scan k is here
    before odometry k + 1: the sim puts them in that order, and the transport hands a session's
    samples over in the order they came (:meth:`~apfnav.common.transport.ZenohTransport.subscribe`).
    (S5) for a placed scan is worked out when the next scan arrives and reported with the next
    placement, so the odometry handler does only the rotation into the world.
    """

    def __init__(self, reach_m: float, buffer: int = 64) -> None:
        self.reach_m = reach_m
        self._buffer = buffer
        self._poses: OrderedDict[float, Odometry] = OrderedDict()
        self._pending: PreparedScan | None = None
        self._history: deque[PlacedScan] = deque(maxlen=3)
        self._changed: dict[float, bool] = {}  # placed scan's stamp -> (S5) against the one two before
        self._scan_stamps = StampOrder(strict=True)
        self._odom_stamps = StampOrder()
        self.latest: PlacedScan | None = None

    def on_scan(self, scan: LaserScan) -> None:
        """Take a scan (refused with InvalidMessageError if its stamp goes backwards, other than to 0).

        A scan re-sent with its odometry (lockstep, priming) is the same scan: taken once. It may come
        after the next odometry has placed the first copy (two keys' callbacks run in either order),
        and placing it again would count its returns twice in a route's evidence grid.
        """
        new_episode = self._scan_stamps.observe(scan.stamp)
        if not new_episode:
            placed = self.latest is not None and scan.stamp <= self.latest.stamp
            if placed or (self._pending is not None and self._pending.stamp == scan.stamp):
                return
        self._pending = prepare_scan(scan, self.reach_m)
        self._settle_change()

    def _settle_change(self) -> None:
        """(S5) for the newest placed scan, against the one placed two before it."""
        if len(self._history) == 3 and self._history[-1].stamp not in self._changed:
            newest, before = self._history[-1], self._history[0]
            self._changed = {newest.stamp: world_changed(newest.xs, newest.ys, *before.wide_world())}

    def on_odom(self, odom: Odometry) -> PlacedScan | None:
        """Remember the pose; the newly placed scan when one older than ``odom`` has its pose now."""
        if self._odom_stamps.observe(odom.stamp):  # a new episode: the old world is gone
            self._poses.clear()
            self._history.clear()
            self._changed.clear()
            self.latest = None
            if self._pending is not None and self._pending.stamp > 0.0:
                self._pending = None
        placed = None
        pending = self._pending
        if pending is not None and pending.stamp < odom.stamp and pending.stamp in self._poses:
            placed = place_prepared(pending, self._poses[pending.stamp])
            if self._history:
                self._settle_change()  # normally done already, when this scan arrived
                placed.changed = self._changed.get(self._history[-1].stamp, False)
            self._history.append(placed)
            self.latest = placed
            self._pending = None
        self._poses[odom.stamp] = odom
        while len(self._poses) > self._buffer:
            self._poses.popitem(last=False)
        return placed
