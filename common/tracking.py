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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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


@dataclass
class Track:
    """One mover: (T1)'s state and covariance at :attr:`stamp`."""

    id: int
    state: np.ndarray  # x, y, vx, vy
    covariance: np.ndarray  # 4 × 4
    stamp: float
    hits: int = 1
    misses: int = 0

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

    def update(self, stamp: float, xs: np.ndarray, ys: np.ndarray) -> list[Track]:
        """One scan's detections at ``stamp``; the confirmed tracks after it. An older stamp than the last
        one starts afresh (a new episode)."""
        if self._stamp is not None and stamp < self._stamp:
            self.tracks, self._stamp = [], None
        cfg = self.config
        for track in self.tracks:
            self._predict(track, stamp)
        detections = np.column_stack([np.asarray(xs, float), np.asarray(ys, float)]).reshape(-1, 2)
        r = cfg.detection_sigma_m**2 * np.eye(2)
        taken: set[int] = set()
        if self.tracks and len(detections):
            pairs = self._assign(detections, r)
            for t, d in pairs:
                self._correct(self.tracks[t], detections[d], r)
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
