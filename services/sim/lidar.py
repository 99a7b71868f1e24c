"""The simulated 2-D lidar (TurtleBot3's LDS-01 by default): one vectorised ray cast per scan.

Beams k = 0 … B−1 leave the sensor (``offset_x_m`` along the heading from the
body's centre) at θ + angle_min + k·Δ, a full turn (Δ = 2π/B). Each beam's range
is its nearest hit among circles (static and moving) and segments (walls and the
four workspace bounds):

(R1) circle: |o + t u − c| = r  ⇒  t = −b − √(b² − c₀), b = (o − c)·u, c₀ = |o − c|² − r²
(R2) segment p₁ + s e: t = (w × e)/(u × e), s = (w × u)/(u × e), w = p₁ − o, 0 ≤ s ≤ 1

Only the (beam, obstacle) pairs whose angular interval contains the beam are
evaluated: an obstacle subtends [φ − asin(r/d), φ + asin(r/d)], a segment the
arc between its ends, and obstacles out of range are dropped first. The pairs
are built with numpy (no per-beam Python loop) and reduced with ``minimum.at``.
Seeded Gaussian noise is added to every return; then REP 117: nothing within
range is +inf, a return nearer than range_min is −inf.
"""

from __future__ import annotations

import math

import numpy as np

from apfnav.common.messages import LaserScan
from apfnav.common.scenario import Lidar, Scenario

_TWO_PI = 2.0 * math.pi
#: Moving circles where they are now: (centre x, centre y, radius) arrays.
Movers = tuple[np.ndarray, np.ndarray, np.ndarray]


def _pairs(k_lo: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(obstacle index, unwrapped beam index) for ``counts[i]`` consecutive beams from ``k_lo[i]``."""
    owner = np.repeat(np.arange(len(counts)), counts)
    shift = np.repeat(k_lo - (np.cumsum(counts) - counts), counts)
    return owner, np.arange(len(owner)) + shift


class LidarModel:
    """Ray casts scans of one scenario's world; noise from a seeded generator (deterministic per episode)."""

    def __init__(self, scenario: Scenario, config: Lidar | None = None) -> None:
        self.config = config or scenario.lidar
        cfg = self.config
        self.increment = _TWO_PI / cfg.beams
        self._beam_angles = np.arange(2 * cfg.beams) * self.increment  # unwrapped: beams k and k + B coincide
        self._inv_increment = 1.0 / self.increment
        self._rng = np.random.default_rng(cfg.seed)
        ws = scenario.workspace
        walls = [(w.x1, w.y1, w.x2, w.y2) for w in scenario.walls]
        bounds = [
            (ws.x_min, ws.y_min, ws.x_max, ws.y_min),
            (ws.x_max, ws.y_min, ws.x_max, ws.y_max),
            (ws.x_max, ws.y_max, ws.x_min, ws.y_max),
            (ws.x_min, ws.y_max, ws.x_min, ws.y_min),
        ]
        self.segments = np.array(walls + bounds, dtype=float).reshape(-1, 4).T.copy()
        x1, y1, x2, y2 = self.segments
        length = np.hypot(x2 - x1, y2 - y1)
        self._unit_ex, self._unit_ey = (x2 - x1) / length, (y2 - y1) / length
        self._normal_dir = np.arctan2(-self._unit_ex, self._unit_ey)  # the angle of (e_y, −e_x)
        self.circles = np.array([(c.x, c.y, c.radius) for c in scenario.obstacles], dtype=float).reshape(-1, 3).T.copy()

    def sensor_origin(self, x: float, y: float, theta: float) -> tuple[float, float]:
        off = self.config.offset_x_m
        return x + off * math.cos(theta), y + off * math.sin(theta)

    def true_ranges(self, x: float, y: float, theta: float, movers: Movers | None = None) -> np.ndarray:
        """Noise-free range of each beam (inf: no hit within range_max), from the body pose (x, y, θ).

        In polar form around the sensor o, with the beam's angle φ relative to an obstacle's
        direction: a circle at distance D gives t = D cos φ − √(r² − D² sin² φ) (R1), a segment
        on the line at perpendicular distance ρ gives t = ρ / cos φ (R2, φ from the normal),
        for the beams inside the obstacle's angular window only.
        """
        cfg = self.config
        ox, oy = self.sensor_origin(x, y, theta)
        cx, cy, r = self.circles
        if movers is not None and len(movers[0]):
            cx, cy, r = (np.concatenate([static, moving]) for static, moving in zip(self.circles, movers, strict=True))
        # Circles: direction, distance, half the angle they subtend; those out of range are dropped.
        dx, dy = cx - ox, cy - oy
        dist = np.hypot(dx, dy)
        near = dist - r < cfg.range_max_m
        dist, r, c_dir = dist[near], r[near], np.arctan2(dy[near], dx[near]) - theta
        half = np.arcsin(np.minimum(r / np.maximum(dist, 1e-12), 1.0))
        # Segments: the line's distance and the direction of its normal seen from o; the arc between the ends.
        x1, y1, x2, y2 = self.segments
        wx, wy = x1 - ox, y1 - oy
        a1, a2 = np.arctan2(wy, wx) - theta, np.arctan2(y2 - oy, x2 - ox) - theta
        delta = np.mod(a2 - a1 + math.pi, _TWO_PI) - math.pi
        cross = wx * self._unit_ey - wy * self._unit_ex  # (p1 − o)·(e_y, −e_x)/|e|
        rho = np.abs(cross)
        s_dir = np.where(cross > 0.0, self._normal_dir, self._normal_dir + math.pi) - theta
        # One window per obstacle, one set of (beam, obstacle) pairs for all of them. Windows start in
        # [0, 2π) and span at most one turn, so beam indices stay below 2B: reduced unwrapped, folded after.
        start = np.mod(np.concatenate([c_dir - half, np.where(delta >= 0.0, a1, a1 + delta)]), _TWO_PI)
        width = np.concatenate([2.0 * half, np.abs(delta)])
        k_lo = np.ceil(start * self._inv_increment - 1e-9).astype(np.int64)
        k_hi = np.floor((start + width) * self._inv_increment + 1e-9).astype(np.int64)
        counts = np.minimum(np.maximum(k_hi - k_lo + 1, 0), cfg.beams)
        owner, beam = _pairs(k_lo, counts)
        split = int(counts[: len(dist)].sum())
        phi = self._beam_angles[beam] - np.concatenate([c_dir, s_dir])[owner]
        on_circle = owner[:split]
        d_c, phi_c = dist[on_circle], phi[:split]
        sin_c = d_c * np.sin(phi_c)
        t_circle = d_c * np.cos(phi_c) - np.sqrt(np.maximum(r[on_circle] ** 2 - sin_c * sin_c, 0.0))
        t_segment = rho[owner[split:] - len(dist)] / np.cos(phi[split:])
        t = np.concatenate([np.maximum(t_circle, 0.0), t_segment])  # inside a circle: range 0
        unwrapped = np.full(2 * cfg.beams, np.inf)  # k_lo ≤ B and a window ≤ B beams: index < 2B
        np.minimum.at(unwrapped, beam, t)
        ranges = unwrapped.reshape(2, cfg.beams).min(axis=0)
        ranges[ranges > cfg.range_max_m] = np.inf
        return ranges

    def scan(self, stamp: float, x: float, y: float, theta: float, movers: Movers | None = None) -> LaserScan:
        """A full scan from the pose at ``stamp``: true ranges plus seeded noise, then REP 117's ±inf."""
        cfg = self.config
        ranges = self.true_ranges(x, y, theta, movers)
        noise = self._rng.normal(0.0, cfg.noise_std_m, cfg.beams) if cfg.noise_std_m > 0 else 0.0
        measured = ranges + noise  # inf stays inf
        measured[measured > cfg.range_max_m] = np.inf
        measured[measured < cfg.range_min_m] = -np.inf
        return LaserScan(
            stamp=stamp,
            angle_min_rad=0.0,
            angle_max_rad=(cfg.beams - 1) * self.increment,
            angle_increment_rad=self.increment,
            range_min_m=cfg.range_min_m,
            range_max_m=cfg.range_max_m,
            offset_x_m=cfg.offset_x_m,
            ranges_m=measured.tolist(),
        )
