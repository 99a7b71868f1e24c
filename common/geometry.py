"""Geometry every core shares: clearances, angles and the plant's motion.

One formula per quantity, used by the sim (collisions, the summary's
clearance), the planner (the field's d_i) and the collision monitor, so the
three can never disagree about how close the robot is to something:

(G1) circle clearance d_i = ‖p − c_i‖ − (r_i + r_b), with unit normal n_i = (p − c_i)/‖p − c_i‖
(G2) segment clearance d_j = dist(p, segment_j) − r_b, with the unit normal from the nearest point
(G3) bounds clearance = min(x − x_min, x_max − x, y − y_min, y_max − y) − r_b
(G4) exact zero-order-hold arc step of ẋ = v cos φ, ẏ = v sin φ, φ̇ = ω
(G5) polygon clearance = ± min_j dist(p, edge_j) − r_b, negative when p lies inside (even–odd rule)

Clearances are signed: negative means the body overlaps. All of them take
numpy arrays of obstacles and evaluate them in one pass.
"""

from __future__ import annotations

import math

import numpy as np

from .messages import Workspace

#: Below this a distance counts as zero when a direction is taken from it.
_TINY_M = 1e-12

#: ``np.clip`` without its wrapper's argument checks (the same ufunc, so the same bits), a few µs less a call
#: on the one- to few-element arrays a step works on.
clip = np._core.umath.clip


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def circle_clearances(
    dx: np.ndarray, dy: np.ndarray, grown_radii_m: np.ndarray, dist_sq: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G1): (clearance d_i, n_x, n_y) for offsets (dx, dy) = p − c_i to circles whose radii are grown by r_b.

    The distance is √(dx² + dy²); ``dist_sq`` passes dx² + dy² when the caller has it already
    (the planner's preselection does), so it is not computed twice.
    """
    dist = np.sqrt(dx * dx + dy * dy if dist_sq is None else dist_sq)
    safe = np.maximum(dist, _TINY_M)
    return dist - grown_radii_m, dx / safe, dy / safe


def segment_clearances(
    x: float,
    y: float,
    x1: np.ndarray,
    y1: np.ndarray,
    x2: np.ndarray,
    y2: np.ndarray,
    body_radius_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G2): (clearance d_j, n_x, n_y) of a body at (x, y) to line segments (x1, y1)–(x2, y2).

    The nearest point is the projection of p on the segment, clamped to its ends;
    a segment of zero length is a point.
    """
    sx, sy = x2 - x1, y2 - y1
    length_sq = sx * sx + sy * sy
    t = clip(((x - x1) * sx + (y - y1) * sy) / np.maximum(length_sq, _TINY_M), 0.0, 1.0)
    dx = x - (x1 + t * sx)
    dy = y - (y1 + t * sy)
    dist = np.sqrt(dx * dx + dy * dy)
    safe = np.maximum(dist, _TINY_M)
    return dist - body_radius_m, dx / safe, dy / safe


def inside_circles(xs: np.ndarray, ys: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Per point (xs, ys): does it lie strictly inside any of ``circles``, (x, y, radius) rows?"""
    dx = np.asarray(xs, dtype=float)[:, None] - circles[None, :, 0]
    dy = np.asarray(ys, dtype=float)[:, None] - circles[None, :, 1]
    return np.any(dx * dx + dy * dy < circles[None, :, 2] ** 2, axis=1)


def bounds_clearance(x: float, y: float, workspace: Workspace, body_radius_m: float) -> float:
    """(G3): clearance of the body to the nearest workspace bound (negative: outside)."""
    ws = workspace
    return min(x - ws.x_min, ws.x_max - x, y - ws.y_min, ws.y_max - y) - body_radius_m


def approaching_bounds(
    x: float, y: float, ux: float, uy: float, workspace: Workspace, body_radius_m: float, within_m: float
) -> bool:
    """True when moving along (ux, uy) approaches a bound whose clearance (G3) is below ``within_m``."""
    ws, r = workspace, body_radius_m
    return bool(
        (x - r - ws.x_min < within_m and ux < 0.0)
        or (ws.x_max - x - r < within_m and ux > 0.0)
        or (y - r - ws.y_min < within_m and uy < 0.0)
        or (ws.y_max - y - r < within_m and uy > 0.0)
    )


def _sinc(x: float) -> float:
    """sin(x)/x, with its Taylor series near 0 to avoid 0/0."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


def arc_step(x: float, y: float, theta: float, v: float, omega: float, dt: float) -> tuple[float, float, float]:
    """(G4): exact zero-order-hold step of the unicycle over ``dt``.

    Along the arc the robot covers the chord 2(v/ω) sin(ωdt/2) = v·dt·sinc(ωdt/2)
    in the direction θ + ωdt/2, so the formula holds for ω = 0 without a branch.
    """
    half = 0.5 * omega * dt
    chord = v * dt * _sinc(half)
    heading = theta + half
    return x + chord * math.cos(heading), y + chord * math.sin(heading), theta + omega * dt


def polygon_clearance(x: float, y: float, xs: np.ndarray, ys: np.ndarray, body_radius_m: float) -> float:
    """(G5): clearance of the body at (x, y) to the polygon with vertices (xs, ys) in order (either
    way round): the distance to its nearest edge less r_b, negative by that distance plus r_b inside."""
    x2, y2 = np.roll(xs, -1), np.roll(ys, -1)
    edge, _, _ = segment_clearances(x, y, xs, ys, x2, y2, 0.0)
    # Even–odd: the edges that straddle the horizontal through p, crossed to the right of p.
    straddles = (ys > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_x = xs + (y - ys) * (x2 - xs) / (y2 - ys)
    inside = bool(np.count_nonzero(straddles & (cross_x > x)) % 2)
    nearest = float(np.min(edge))
    return (-nearest if inside else nearest) - body_radius_m
