"""The scenario's world as arrays, and where its moving obstacles are at any sim time.

Movers are a pure function of the scenario and the sim time (no state to step),
so the sim, the lidar and the Rerun bridge all place them identically, and a
lockstep run stays deterministic:

(W1) constant velocity reflected at the workspace bounds: along each axis the
     centre moves on [lo, hi] = [min + r, max − r] as a triangle wave of x₀ + v t;
(W2) back and forth along the polyline (x, y) → waypoints… at ``speed``: the arc
     length s(t) = speed · t folded onto [0, L] and back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scenario import Mover, Scenario


def fold(u: np.ndarray | float, length: np.ndarray | float) -> np.ndarray:
    """u folded back and forth onto [0, length] (a triangle wave of period 2·length)."""
    length = np.maximum(length, 1e-12)
    m = np.mod(u, 2.0 * length)
    return np.where(m <= length, m, 2.0 * length - m)


@dataclass(frozen=True)
class MoverPaths:
    """Every mover of a scenario, ready to be placed at any time t (W1, W2)."""

    radii: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    lo_x: np.ndarray
    hi_x: np.ndarray
    lo_y: np.ndarray
    hi_y: np.ndarray
    polylines: tuple[tuple[int, np.ndarray, np.ndarray, float], ...]  # (index, points, cumulative length, speed)

    @classmethod
    def of(cls, scenario: Scenario) -> MoverPaths:
        movers, ws = scenario.movers, scenario.workspace
        r = np.array([m.radius for m in movers], dtype=float)
        polylines = tuple(_polyline(i, m) for i, m in enumerate(movers) if m.waypoints is not None)
        return cls(
            radii=r,
            x0=np.array([m.x for m in movers], dtype=float),
            y0=np.array([m.y for m in movers], dtype=float),
            vx=np.array([m.vx or 0.0 for m in movers], dtype=float),
            vy=np.array([m.vy or 0.0 for m in movers], dtype=float),
            lo_x=ws.x_min + r,
            hi_x=ws.x_max - r,
            lo_y=ws.y_min + r,
            hi_y=ws.y_max - r,
            polylines=polylines,
        )

    @property
    def count(self) -> int:
        return len(self.radii)

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(W1)/(W2): the centres at sim time ``t_s``."""
        xs = self.lo_x + fold(self.x0 - self.lo_x + self.vx * t_s, self.hi_x - self.lo_x)
        ys = self.lo_y + fold(self.y0 - self.lo_y + self.vy * t_s, self.hi_y - self.lo_y)
        for index, points, cumulative, speed in self.polylines:
            s = float(fold(speed * t_s, float(cumulative[-1])))
            k = max(0, min(int(np.searchsorted(cumulative, s, side="right")) - 1, len(points) - 2))
            span = cumulative[k + 1] - cumulative[k]
            frac = 0.0 if span <= 0.0 else (s - cumulative[k]) / span
            xs[index], ys[index] = points[k] + frac * (points[k + 1] - points[k])
        return xs, ys


def _polyline(index: int, mover: Mover) -> tuple[int, np.ndarray, np.ndarray, float]:
    points = [(mover.x, mover.y)] + [(float(w[0]), float(w[1])) for w in mover.waypoints or []]
    unique = [points[0]] + [p for prev, p in zip(points, points[1:], strict=False) if p != prev]
    if len(unique) == 1:
        unique.append(unique[0])
    arr = np.array(unique, dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(arr, axis=0).T))])
    return index, arr, cumulative, float(mover.speed or 0.0)
