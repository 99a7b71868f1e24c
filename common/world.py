"""The scenario's world as arrays, and where its moving obstacles are at any sim time.

Movers are a pure function of the scenario and the sim time (no state to step),
so the sim, the lidar and the Rerun bridge all place them identically, and a
lockstep run stays deterministic:

(W1) constant velocity reflected at the workspace bounds: along each axis the
     centre moves on [lo, hi] = [min + r, max − r] as a triangle wave of x₀ + v t;
(W2) back and forth along the polyline (x, y) → waypoints… at ``speed``: the arc
     length s(t) = speed · t folded onto [0, L] and back.
(W3) pedestrians (a ``goal`` and a ``speed`` v⁰): the social-force model of Helbing & Molnár (1995), in the
     circular form of Helbing, Farkas & Vicsek (2000), integrated at a fixed 20 ms from t = 0 (semi-implicit
     Euler), so their paths are still a function of t alone, however the world is sampled:
     dv_i/dt = (v⁰ e_i − v_i)/τ + Σ_j w(φ_ij) A e^((r_i + r_j − d_ij)/B) n_ij + Σ_k A e^((r_i − d_ik)/B) n_ik,
     e_i towards the goal (the start again once within 0.3 m, and so back and forth), j the other
     pedestrians (d_ij between centres, n_ij from j to i), k the workspace's edges, walls and circles
     (d_ik to the surface); w(φ) = λ + (1 − λ)(1 + cos φ)/2 weighs those out of sight (φ the angle
     between i's heading and the way to j); A = 2 m/s², B = 0.3 m, τ = 0.5 s, λ = 0.5; ‖v_i‖ ≤ 1.3 v⁰.
     They do not see the robot (the worst case for it: nobody steps aside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import segment_clearances
from .obstacles import map_segments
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
    #: (W3) the pedestrians, if any.
    crowd: Crowd | None = None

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
            crowd=Crowd.of(scenario),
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
        if self.crowd is not None:
            xs[self.crowd.index], ys[self.crowd.index] = self.crowd.positions(t_s)
        return xs, ys


def _polyline(index: int, mover: Mover) -> tuple[int, np.ndarray, np.ndarray, float]:
    points = [(mover.x, mover.y)] + [(float(w[0]), float(w[1])) for w in mover.waypoints or []]
    unique = [points[0]] + [p for prev, p in zip(points, points[1:], strict=False) if p != prev]
    if len(unique) == 1:
        unique.append(unique[0])
    arr = np.array(unique, dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(arr, axis=0).T))])
    return index, arr, cumulative, float(mover.speed or 0.0)


#: (W3) the social force's constants (Helbing, Farkas & Vicsek 2000), its step and its turning radius.
SOCIAL_A_MPS2 = 2.0
SOCIAL_B_M = 0.3
SOCIAL_TAU_S = 0.5
SOCIAL_LAMBDA = 0.5
SOCIAL_STEP_S = 0.02
SOCIAL_MAX_SPEED_FACTOR = 1.3
SOCIAL_TURN_M = 0.3


@dataclass
class Crowd:
    """(W3): the pedestrians' paths, integrated from t = 0 on demand and kept (a function of t alone)."""

    index: np.ndarray  # the pedestrians' indices among the scenario's movers
    radii: np.ndarray
    starts: np.ndarray  # (n, 2)
    goals: np.ndarray  # (n, 2)
    speeds: np.ndarray
    #: The edges they keep off: the workspace's sides and the walls (x1, y1, x2, y2 rows), and circles (x, y, r).
    segments: np.ndarray
    circles: np.ndarray
    _positions: list[np.ndarray] = field(default_factory=list)
    _velocity: np.ndarray | None = None
    _heading_to_goal: np.ndarray | None = None

    @classmethod
    def of(cls, scenario: Scenario) -> Crowd | None:
        picked = [(i, m) for i, m in enumerate(scenario.movers) if m.goal is not None]
        if not picked:
            return None
        crowd = cls(
            index=np.array([i for i, _ in picked], dtype=np.int64),
            radii=np.array([m.radius for _, m in picked], dtype=float),
            starts=np.array([(m.x, m.y) for _, m in picked], dtype=float),
            goals=np.array([m.goal for _, m in picked], dtype=float),
            speeds=np.array([m.speed for _, m in picked], dtype=float),
            segments=map_segments(scenario.obstacle_map()),
            circles=np.array([(c.x, c.y, c.radius) for c in scenario.obstacles], dtype=float).reshape(-1, 3),
        )
        crowd._positions.append(crowd.starts.copy())
        crowd._velocity = np.zeros_like(crowd.starts)
        crowd._heading_to_goal = np.ones(len(picked), dtype=bool)
        return crowd

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The centres at sim time ``t_s`` (linear between the 20 ms steps)."""
        k = max(0.0, t_s) / SOCIAL_STEP_S
        whole = int(math.floor(k + 1e-9))
        while len(self._positions) <= whole + 1:
            self._step()
        frac = min(1.0, max(0.0, k - whole))
        a, b = self._positions[whole], self._positions[whole + 1]
        p = a if frac == 0.0 else a + frac * (b - a)
        return p[:, 0].copy(), p[:, 1].copy()

    def _step(self) -> None:
        p, v = self._positions[-1], self._velocity
        assert v is not None and self._heading_to_goal is not None
        target = np.where(self._heading_to_goal[:, None], self.goals, self.starts)
        arrived = np.hypot(*(target - p).T) < SOCIAL_TURN_M
        self._heading_to_goal = np.where(arrived, ~self._heading_to_goal, self._heading_to_goal)
        target = np.where(self._heading_to_goal[:, None], self.goals, self.starts)
        to_goal = target - p
        e = to_goal / np.maximum(np.hypot(*to_goal.T), 1e-9)[:, None]
        accel = (self.speeds[:, None] * e - v) / SOCIAL_TAU_S + self._pedestrians(p, v) + self._edges(p)
        v = v + SOCIAL_STEP_S * accel
        speed = np.hypot(*v.T)
        cap = SOCIAL_MAX_SPEED_FACTOR * self.speeds
        v = v * np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
        self._velocity = v
        self._positions.append(p + SOCIAL_STEP_S * v)

    def _pedestrians(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Σ_j w(φ_ij) A e^((r_i + r_j − d_ij)/B) n_ij of (W3)."""
        offset = p[:, None, :] - p[None, :, :]  # i − j
        d = np.hypot(offset[..., 0], offset[..., 1])
        np.fill_diagonal(d, np.inf)
        n = offset / np.maximum(d, 1e-9)[..., None]
        push = SOCIAL_A_MPS2 * np.exp((self.radii[:, None] + self.radii[None, :] - d) / SOCIAL_B_M)
        speed = np.hypot(*v.T)
        heading = v / np.maximum(speed, 1e-9)[:, None]
        cos_phi = np.where(speed[:, None] > 1e-9, -np.einsum("ik,ijk->ij", heading, n), 1.0)
        weight = SOCIAL_LAMBDA + (1.0 - SOCIAL_LAMBDA) * (1.0 + cos_phi) / 2.0
        return np.einsum("ij,ijk->ik", weight * push, n)

    def _edges(self, p: np.ndarray) -> np.ndarray:
        """Σ_k A e^((r_i − d_ik)/B) n_ik of (W3): the workspace's sides, the walls and the circles."""
        x, y = p[:, 0:1], p[:, 1:2]
        s = self.segments
        clearance, nx, ny = segment_clearances(x, y, s[:, 0], s[:, 1], s[:, 2], s[:, 3], 0.0)  # (n, m)
        push = SOCIAL_A_MPS2 * np.exp((self.radii[:, None] - clearance) / SOCIAL_B_M)
        out = np.column_stack([np.sum(push * nx, axis=1), np.sum(push * ny, axis=1)])
        if len(self.circles):
            dx, dy = x - self.circles[:, 0], y - self.circles[:, 1]
            dist = np.maximum(np.hypot(dx, dy), 1e-9)
            push = SOCIAL_A_MPS2 * np.exp((self.radii[:, None] + self.circles[:, 2] - dist) / SOCIAL_B_M)
            out += np.column_stack([np.sum(push * dx / dist, axis=1), np.sum(push * dy / dist, axis=1)])
        return out
