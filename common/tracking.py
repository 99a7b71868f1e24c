"""Movers tracked from detections: a constant-velocity Kalman filter per track, one assignment per scan.

The pure core of issue 23's second part (no I/O, no clock): detections (x, y) at a stamp in, tracks
(id, position, velocity, covariance) out. The planner's field and the collision monitor are to act on
:meth:`Track.predicted` positions over a short horizon.

(T1) State s = (x, y, vx, vy); over Δt, s ← F s with F = [[I, Δt I], [0, I]], and P ← F P Fᵀ + Q with the
     white-acceleration Q = σ_a² [[Δt⁴/4 I, Δt³/2 I], [Δt³/2 I, Δt² I]] (Bar-Shalom et al. 2001, §6.3).
(T2) A detection z = (x, y) + noise of σ_z: H = [I 0], R = σ_z² I; innovation y = z − H s, S = H P Hᵀ + R,
     gain K = P Hᵀ S⁻¹, s ← s + K y, P ← (I − K H) P (Joseph form, so P stays symmetric positive).
(T3) Association: the squared Mahalanobis distance d² = yᵀ S⁻¹ y of every (track, detection) pair, pairs
     beyond the χ²(2) gate set apart, then the assignment of least total d² by
     ``scipy.optimize.linear_sum_assignment``; a detection left over starts a track, a track missed
     ``max_misses`` scans in a row ends.
(T4) A track is confirmed after ``confirm_hits`` hits: before that it may be clutter, and is not reported.
(T0) Detections: the returns that move (the planner's scan grid had seen their cells empty), split into
     pieces as (S3). A piece with ends a, b and mean m, seen from the sensor o, is a disc of radius
     r̂ = clip(½‖b − a‖, r_min, r_max) centred at m + (2/π) r̂ (m − o)/‖m − o‖: the returns lie on the near
     half of the disc, whose arc's centroid is 2r/π in front of the centre.
(T5) Predicted clearance: track j (p_j, v_j at t_j) at the step's time t is at c_j = p_j + v_j (t − t_j). With
     Δp = p − c_j and Δv = v_robot − v_j, its time of closest approach is
     t*_j = clip(−Δp·Δv / ‖Δv‖², 0, T_h) (0 when ‖Δv‖ ≈ 0), where the offset is w_j = Δp + Δv t*_j; the
     robot's velocity is the one it means to drive at (the cruising speed along the pull), not its own: a
     robot braking for a mover would otherwise see the mover come closer for braking, and stop in its path. The
     field's term for it has the clearance d_j = ‖w_j‖ − r̂_j − m − r_b + κ_t t*_j (the body's clearance at
     closest approach, discounted by how far off that is) and the normal w_j/‖w_j‖: it pushes the way that
     widens the miss, so the robot passes behind a mover that would cross its path, steps out of the way of
     one coming at it, and, with nothing about to meet it, feels the mover's present body (t* = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .geometry import clip
from .messages import TrackedMover, Tracks
from .scan import object_pieces

#: (T3) χ²(2) at 0.999: a detection farther than this (in d²) from a track's prediction is not its.
GATE_CHI2 = 13.8
#: A distance that no gated pair reaches, for the assignment's forbidden cells.
_FORBIDDEN = 1e9


@dataclass(frozen=True)
class TrackerConfig:
    #: (T1) the movers' acceleration noise, m/s² (walking people turn and slow at about this).
    accel_sigma_mps2: float = 0.5
    #: (T2) a detection's position noise, m (a piece's centre: the LDS-01's 1 cm over a few beams).
    detection_sigma_m: float = 0.02
    #: (T3) scans in a row without a detection after which a track ends.
    max_misses: int = 3
    #: (T4) hits before a track is reported.
    confirm_hits: int = 3
    #: A new track's speed is unknown: its velocity variance, (m/s)².
    initial_speed_var: float = 1.0
    #: (T0) the radii a detection may take, m.
    min_radius_m: float = 0.05
    max_radius_m: float = 0.6
    #: (T5) how far ahead closest approaches are looked for, s; the room kept beyond a mover's radius, m;
    #: and κ_t, m/s: a closest approach t* away counts as κ_t t* more clearance.
    horizon_s: float = 3.0
    margin_m: float = 0.1
    time_discount_mps: float = 0.1
    #: (T5) the robot's velocity is taken as this speed along the pull, m/s (the Waffle Pi's top speed).
    cruise_mps: float = 0.26
    #: (T5) the normal leans this far (m) to the right of the relative motion, so a dead-on course has a side.
    lean_m: float = 0.1
    #: (T5) a track's clearance is taken no smaller than this, m: on a collision course the push is strong
    #: but finite, so two movers' pushes still add up to a direction.
    floor_m: float = 0.05
    #: A track between these speeds is on the move, m/s: it pushes by (T5), and its returns teach the route's
    #: grid no wall; slower, it is left to the scan's pieces; faster, it is a detection's centre jumping.
    moving_mps: float = 0.1
    max_speed_mps: float = 1.5
    #: (T0) a piece moves when this share of its returns do; a piece of fewer returns is no one (a person at
    #: 3 m is 9 of the LDS-01's 1° beams; a wall far off at a grazing angle is single returns).
    moving_fraction: float = 0.8
    min_returns: int = 3
    #: Returns this far from the body's centre are tracked (the LDS-01 sees people clearly to about 3 m).
    range_m: float = 3.0


@dataclass
class Track:
    """One mover: (T1)'s state and covariance at :attr:`stamp`."""

    id: int
    state: np.ndarray  # x, y, vx, vy
    covariance: np.ndarray  # 4 × 4
    stamp: float
    hits: int = 1
    misses: int = 0
    #: (T0) the disc's radius, the mean of its detections'.
    radius: float = 0.0

    @property
    def position(self) -> tuple[float, float]:
        return float(self.state[0]), float(self.state[1])

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.state[2]), float(self.state[3])

    def predicted(self, horizon_s: float) -> tuple[float, float]:
        """Where (T1) puts it ``horizon_s`` after its stamp (constant velocity)."""
        return float(self.state[0] + horizon_s * self.state[2]), float(self.state[1] + horizon_s * self.state[3])


def transition(dt: float, accel_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(T1): F and Q over ``dt``."""
    eye = np.eye(2)
    f = np.block([[eye, dt * eye], [np.zeros((2, 2)), eye]])
    q = accel_sigma**2 * np.block([[dt**4 / 4 * eye, dt**3 / 2 * eye], [dt**3 / 2 * eye, dt**2 * eye]])
    return f, q


_H = np.hstack([np.eye(2), np.zeros((2, 2))])


@dataclass
class Tracker:
    """Tracks from the detections of each scan, in stamp order ((T1)–(T4))."""

    config: TrackerConfig = field(default_factory=TrackerConfig)
    tracks: list[Track] = field(default_factory=list)
    _next_id: int = 1
    _stamp: float | None = None

    def update(self, stamp: float, xs: np.ndarray, ys: np.ndarray, radii: np.ndarray | None = None) -> list[Track]:
        """One scan's detections at ``stamp`` (their (T0) ``radii``: 0 when not given); the confirmed tracks
        after it. An older stamp than the last one starts afresh (a new episode)."""
        if self._stamp is not None and stamp < self._stamp:
            self.tracks, self._stamp = [], None
        cfg = self.config
        for track in self.tracks:
            self._predict(track, stamp)
        detections = np.column_stack([np.asarray(xs, float), np.asarray(ys, float)]).reshape(-1, 2)
        sizes = np.zeros(len(detections)) if radii is None else np.asarray(radii, float)
        r = cfg.detection_sigma_m**2 * np.eye(2)
        taken: set[int] = set()
        if self.tracks and len(detections):
            pairs = self._assign(detections, r)
            for t, d in pairs:
                track = self.tracks[t]
                self._correct(track, detections[d], r)
                track.radius += float(sizes[d] - track.radius) / track.hits
                taken.add(d)
            matched = {t for t, _ in pairs}
            for t, track in enumerate(self.tracks):
                if t not in matched:
                    track.misses += 1
        else:
            for track in self.tracks:
                track.misses += 1
        self.tracks = [t for t in self.tracks if t.misses <= cfg.max_misses]
        for d, (x, y) in enumerate(detections):
            if d not in taken:
                self.tracks.append(self._started(x, y, stamp))
                self.tracks[-1].radius = float(sizes[d])
        self._stamp = stamp
        return self.confirmed()

    def confirmed(self) -> list[Track]:
        """(T4): the tracks seen often enough to report."""
        return [t for t in self.tracks if t.hits >= self.config.confirm_hits]

    def _predict(self, track: Track, stamp: float) -> None:
        dt = max(0.0, stamp - track.stamp)
        f, q = transition(dt, self.config.accel_sigma_mps2)
        track.state = f @ track.state
        track.covariance = f @ track.covariance @ f.T + q
        track.stamp = stamp

    def _assign(self, detections: np.ndarray, r: np.ndarray) -> list[tuple[int, int]]:
        """(T3): (track index, detection index) pairs within the gate, least total d²."""
        from scipy.optimize import linear_sum_assignment

        cost = np.full((len(self.tracks), len(detections)), _FORBIDDEN)
        for t, track in enumerate(self.tracks):
            s = _H @ track.covariance @ _H.T + r
            innovation = detections - track.state[:2]
            d2 = np.einsum("ij,jk,ik->i", innovation, np.linalg.inv(s), innovation)
            cost[t] = np.where(d2 <= GATE_CHI2, d2, _FORBIDDEN)
        rows, cols = linear_sum_assignment(cost)
        return [(int(t), int(d)) for t, d in zip(rows, cols, strict=True) if cost[t, d] < _FORBIDDEN]

    def _correct(self, track: Track, z: np.ndarray, r: np.ndarray) -> None:
        """(T2), Joseph form."""
        p = track.covariance
        s = _H @ p @ _H.T + r
        k = p @ _H.T @ np.linalg.inv(s)
        track.state = track.state + k @ (z - _H @ track.state)
        a = np.eye(4) - k @ _H
        track.covariance = a @ p @ a.T + k @ r @ k.T
        track.hits += 1
        track.misses = 0

    def _started(self, x: float, y: float, stamp: float) -> Track:
        cfg = self.config
        covariance = np.diag([cfg.detection_sigma_m**2] * 2 + [cfg.initial_speed_var] * 2)
        track = Track(self._next_id, np.array([x, y, 0.0, 0.0]), covariance, stamp)
        self._next_id += 1
        return track


class Returns(NamedTuple):
    """One scan's returns in the tracking range, as (T0) takes them: world points in beam order, their beam
    indices of ``beams``, which of them move (the route's grid had seen their cells empty), and the sensor."""

    xs: np.ndarray
    ys: np.ndarray
    beam: np.ndarray
    beams: int
    moving: np.ndarray
    sensor: tuple[float, float]


def detections(returns: Returns, config: TrackerConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T0) of a scan's ``returns``: the disc of each piece of ``min_returns`` or more that moves (at least
    ``moving_fraction`` of its returns) and is no wider than a mover, as (centre xs, centre ys, radii).
    A wall's end coming into view moves for a scan or two in a few of its returns: the rest of its piece,
    and its length, say it is a wall."""
    xs, ys, beam, beams, moving, sensor = returns
    empty = np.empty(0)
    if not len(xs):
        return empty, empty, empty
    _, points, starts = object_pieces(xs, ys, beam, beams, sensor[0], sensor[1])
    ends = np.append(starts[1:], len(points))
    px, py = xs[points], ys[points]
    count = ends - starts
    share = np.add.reduceat(moving[points].astype(float), starts) / count
    half = 0.5 * np.hypot(px[ends - 1] - px[starts], py[ends - 1] - py[starts])
    pick = (share >= config.moving_fraction) & (half <= config.max_radius_m) & (count >= config.min_returns)
    if not pick.any():
        return empty, empty, empty
    mx = np.add.reduceat(px, starts)[pick] / count[pick]
    my = np.add.reduceat(py, starts)[pick] / count[pick]
    radii = np.maximum(half[pick], config.min_radius_m)
    ux, uy = mx - sensor[0], my - sensor[1]
    push = (2.0 / np.pi) * radii / np.maximum(np.hypot(ux, uy), 1e-9)
    return mx + push * ux, my + push * uy, radii


def carried(tracks: np.ndarray, stamp: float) -> tuple[np.ndarray, np.ndarray]:
    """(T1) at constant velocity: where (x, y, vx, vy, radius, stamp) rows put their movers at ``stamp``."""
    return tracks[:, 0] + tracks[:, 2] * (stamp - tracks[:, 5]), tracks[:, 1] + tracks[:, 3] * (stamp - tracks[:, 5])


def predicted_clearances(
    x: float, y: float, vx: float, vy: float, tracks: np.ndarray, stamp: float, config: TrackerConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T5) beyond the bodies' radii: (d_j + r_b, n_x, n_y) per track for a robot at (x, y) moving at (vx, vy)
    at ``stamp``; ``tracks`` are (x, y, vx, vy, radius, stamp) rows (the caller takes off r_b)."""
    cx, cy = carried(tracks, stamp)
    dpx, dpy = x - cx, y - cy
    dvx, dvy = vx - tracks[:, 2], vy - tracks[:, 3]
    rel2 = dvx * dvx + dvy * dvy
    closest = np.where(rel2 > 1e-9, -(dpx * dvx + dpy * dvy) / np.maximum(rel2, 1e-9), 0.0)
    t_star = clip(closest, 0.0, config.horizon_s)
    wx, wy = dpx + dvx * t_star, dpy + dvy * t_star
    # Dead on a collision course w is ~0 and its direction noise: lean it to the right of the relative motion.
    lean = np.where(t_star > 0.0, config.lean_m / np.sqrt(np.maximum(rel2, 1e-18)), 0.0)
    nx_, ny_ = wx + lean * dvy, wy - lean * dvx
    n = np.maximum(np.hypot(nx_, ny_), 1e-9)
    w = np.hypot(wx, wy)
    clearance = w - tracks[:, 4] - config.margin_m + config.time_discount_mps * t_star
    return clearance, nx_ / n, ny_ / n


class MoverTracks:
    """The planner's tracked movers: (T0) detections in, (T1)–(T4) tracks, (T5) clearances out, and the
    confirmed tracks once per scan for ``<ns>/tracks``."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracker = Tracker(self.config)
        #: The confirmed tracks as (x, y, vx, vy, radius, stamp) rows.
        self.rows = np.empty((0, 6))
        self._untaken: list[Track] | None = None
        self._stamp = 0.0

    def observe(self, stamp: float, returns: Returns) -> None:
        """One scan's returns in the tracking range."""
        cx, cy, radii = detections(returns, self.config)
        confirmed = self.tracker.update(stamp, cx, cy, radii)
        self._stamp = stamp
        cfg = self.config
        rows = np.array([[*t.state, t.radius, t.stamp] for t in confirmed], dtype=float).reshape(-1, 6)
        speed = np.hypot(rows[:, 2], rows[:, 3])
        # What acts as a mover: a track on the move, at a walking pace (faster is a detection's centre jumping).
        self.rows = rows[(speed > cfg.moving_mps) & (speed <= cfg.max_speed_mps)]
        self._untaken = confirmed

    def clearances(
        self, stamp: float, x: float, y: float, vx: float, vy: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T5) for a robot at (x, y) moving at (vx, vy) at ``stamp``: (d_j + r_b, n_x, n_y) per track."""
        return predicted_clearances(x, y, vx, vy, self.rows, stamp, self.config)

    def unmapped_discs(self) -> np.ndarray | None:
        """Every track after the last scan but those confirmed standing still, as (x, y, radius + margin)
        rows (None: none): what the route's grid is not to learn as a wall. A new track may be a mover
        still unconfirmed; one confirmed slower than ``moving_mps`` is left for the grid to learn."""
        cfg = self.config
        keep = [
            t
            for t in self.tracker.tracks
            if t.misses == 0 and (t.hits < cfg.confirm_hits or math.hypot(t.state[2], t.state[3]) > cfg.moving_mps)
        ]
        if not keep:
            return None
        return np.array([(t.state[0], t.state[1], t.radius + cfg.margin_m) for t in keep], dtype=float)

    def explains(self, xs: np.ndarray, ys: np.ndarray, stamp: float) -> np.ndarray:
        """Per point: does it lie on a confirmed track's disc (+ margin) where the track puts it at ``stamp``?"""
        rows = self.rows
        if not len(rows) or not len(xs):
            return np.zeros(len(xs), dtype=bool)
        cx, cy = carried(rows, stamp)
        gap = np.hypot(np.asarray(xs)[:, None] - cx[None, :], np.asarray(ys)[:, None] - cy[None, :])
        return np.any(gap <= (rows[:, 4] + self.config.margin_m)[None, :], axis=1)

    def take(self) -> Tracks | None:
        """The confirmed tracks after the last scan as a message, once (None until another scan is observed)."""
        taken, self._untaken = self._untaken, None
        if taken is None:
            return None
        return Tracks(
            stamp=self._stamp,
            tracks=[
                TrackedMover(
                    id=t.id,
                    x=float(t.state[0]),
                    y=float(t.state[1]),
                    vx=float(t.state[2]),
                    vy=float(t.state[3]),
                    radius=float(t.radius),
                    covariance=t.covariance.ravel().tolist(),
                )
                for t in taken
            ],
        )

    def reset(self) -> None:
        """A new episode: no track carries over."""
        self.tracker = Tracker(self.config)
        self.rows = np.empty((0, 6))
        self._untaken = None
