"""The potential field's equations and the goal checker, as named pure functions.

the corrected forms of docs/contract/equations.md (not the source paper's). With p = (x, y), goal g,
e = p − g, ρ = ‖e‖, and the clearance d_i and normal n_i of (G1)/(G2) in
:mod:`apfnav.common.geometry`:

(A2) F_att = −k_att e                                  from U_att = ½ k_att ρ²
(A2c) conic beyond ρ_c (Choset et al., ch. 4): F_att = −k_att ρ_c e/ρ for ρ > ρ_c, from
     U_att = k_att ρ_c ρ − ½ k_att ρ_c² (continuous with (A2) at ρ = ρ_c; the smooth profile's)
(A2s) sub-goal pull: F_att = −k_att ρ_c e/ρ at any distance (a sub-goal on a route (P5) gives
     the direction to drive, not a place to stop at)
(A3) ‖F_rep,i‖ = f(ρ) k_rep (1/d_i − 1/q*) d_i⁻², along n_i, for d_i < q*
     (from U_rep,i = ½ k_rep (1/d_i − 1/q*)²)
(A4) Ge–Cui factor f(ρ) = min(1, ρ/ρ_ref)^n on U_rep, adding the pull
     F_gc = −½ k_rep Σ(1/d_i − 1/q*)² f′(ρ) e/ρ
(A5) goal-side vortex λ ‖F_rep,i‖ s_i R₉₀ n_i, s_i = ±1 so the tangent points towards the goal (smooth
     profile: s_i = 0 for an obstacle right behind, where no side is nearer the goal)
(A6) φ_des = atan2(F_y, F_x)
(A7) point-mass step (paper eqs. 21–27, corrected): V = |v| F/‖F‖ + (F/m) τ, ‖V‖ ≤ v_cap,
     p_des = p + V τ
(A8) route hold, on a route only: with â = F_att/‖F_att‖ and c = −F_rep·â the repulsion's push against the
     sub-goal pull, F_rep ← F_rep + max(0, c − (1−κ)‖F_att‖) â, so F·â ≥ κ‖F_att‖: the field can turn
     the robot off a route's line but never cancel its progress along it (the route has the room)
(C1) goal checker: reached when within the tolerance, at rest, and (if the goal has one)
     aligned to the final heading; within the tolerance and at rest (or already aligning)
     but not aligned: turn in place.

Every function takes plain floats or numpy arrays over the obstacles in reach;
the order of the floating-point operations is part of the contract (lockstep
runs are bit-for-bit reproducible).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .geometry import wrap_angle


def attractive_force(ex: float, ey: float, k_att: float) -> tuple[float, float]:
    """(A2): F_att = −k_att (p − g), with (ex, ey) = p − g."""
    return -k_att * ex, -k_att * ey


def conic_attractive_force(ex: float, ey: float, k_att: float, conic_radius_m: float) -> tuple[float, float]:
    """(A2c): (A2) within ρ_c of the goal, beyond it the same pull as at ρ_c (magnitude k_att ρ_c)."""
    rho = math.hypot(ex, ey)
    if rho <= conic_radius_m:
        return -k_att * ex, -k_att * ey
    scale = k_att * conic_radius_m / rho
    return -scale * ex, -scale * ey


def subgoal_pull(ex: float, ey: float, k_att: float, conic_radius_m: float) -> tuple[float, float]:
    """(A2s): the conic pull of (A2c) towards a sub-goal, whatever its distance (needs ρ > 0)."""
    scale = k_att * conic_radius_m / math.hypot(ex, ey)
    return -scale * ex, -scale * ey


def repulsive_magnitudes(
    clearances_m: np.ndarray, k_rep: float, q_star_m: float, factor: float
) -> tuple[np.ndarray, np.ndarray]:
    """(A3): (‖F_rep,i‖, slack_i = 1/d_i − 1/q*) for clearances already inside q*, scaled by f(ρ)."""
    d = clearances_m
    slack = 1.0 / d - 1.0 / q_star_m
    return factor * k_rep * slack / (d * d), slack


def goal_factor(rho_m: float, n: float, rho_ref_m: float) -> tuple[float, float]:
    """(A4): (f(ρ), f′(ρ)) of f(ρ) = min(1, ρ/ρ_ref)^n."""
    if rho_m >= rho_ref_m:
        return 1.0, 0.0
    ratio = rho_m / rho_ref_m
    return ratio**n, n * ratio ** (n - 1.0) / rho_ref_m


def goal_factor_pull(slack: np.ndarray, factor_slope: float, rho_m: float, k_rep: float) -> float:
    """(A4): the coefficient c of the goal pull F_gc = −c (p − g), c = ½ k_rep Σ slack_i² f′(ρ) / ρ."""
    return 0.5 * k_rep * float(np.dot(slack, slack)) * factor_slope / rho_m


#: (A5), smooth profile: a tangent this square to the way (|t · ĝ| below it) behind the robot has no side.
VORTEX_TIE = 0.05


def vortex_force(
    magnitudes: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    ex: float,
    ey: float,
    gain: float,
    ahead_only: bool | np.ndarray = False,
) -> tuple[float, float]:
    """(A5): Σ λ ‖F_rep,i‖ t_i with t_i = s_i (−n_y, n_x), s_i = sign(t_i · (g − p)), ties → +1 (CCW).

    ``ahead_only`` (the smooth profile; an array: for the terms it marks): no vortex from an obstacle right
    behind the robot (n_i · ĝ > 0 and |t_i · ĝ| < 0.05, ĝ the unit way to the goal): there a vortex has no
    side to choose (both tangents are square to the way) and its sign flips at each step; ahead, the tie is
    the saddle it exists to break.
    """
    side = np.where(-ny * -ex + nx * -ey >= 0.0, 1.0, -1.0)
    if np.any(ahead_only):
        rho = math.hypot(ex, ey)
        if rho > 0.0:
            behind = (nx * -ex + ny * -ey > 0.0) & (np.abs(-ny * -ex + nx * -ey) < VORTEX_TIE * rho) & ahead_only
            side = np.where(behind, 0.0, side)
    weight = gain * magnitudes * side
    return float(np.dot(weight, -ny)), float(np.dot(weight, nx))


def route_hold(rep_x: float, rep_y: float, att_x: float, att_y: float, kappa: float) -> tuple[float, float]:
    """(A8): the repulsion with its push against the pull capped at (1 − κ)‖F_att‖ (unchanged below the cap)."""
    pull = math.hypot(att_x, att_y)
    if pull == 0.0:
        return rep_x, rep_y
    ux, uy = att_x / pull, att_y / pull
    excess = -(rep_x * ux + rep_y * uy) - (1.0 - kappa) * pull
    if excess <= 0.0:
        return rep_x, rep_y
    return rep_x + excess * ux, rep_y + excess * uy


def desired_heading(fx: float, fy: float) -> float:
    """(A6): φ_des = atan2(F_y, F_x) (tan⁻¹(F_y/F_x) would flip by π when F_x < 0)."""
    return math.atan2(fy, fx)


def point_mass_step(
    x: float, y: float, speed_mps: float, fx: float, fy: float, mass_kg: float, tau_s: float, v_cap_mps: float
) -> tuple[float, float]:
    """(A7): p_des = p + V τ with V = |v| F/‖F‖ + (F/m) τ capped at v_cap (needs ‖F‖ > 0)."""
    f_norm = math.hypot(fx, fy)
    vx = speed_mps * fx / f_norm + fx / mass_kg * tau_s
    vy = speed_mps * fy / f_norm + fy / mass_kg * tau_s
    v_norm = math.hypot(vx, vy)
    if v_norm > v_cap_mps:
        vx, vy = vx * v_cap_mps / v_norm, vy * v_cap_mps / v_norm
    return x + vx * tau_s, y + vy * tau_s


def period_from_stamps(previous_s: float | None, stamp_s: float, nominal_s: float, max_factor: float) -> float:
    """τ for (A7): the difference of consecutive odometry stamps, bounded; nominal when there is none."""
    if previous_s is None or stamp_s <= previous_s:
        return nominal_s
    return min(stamp_s - previous_s, max_factor * nominal_s)


GoalVerdict = Literal["approach", "align", "reached"]


@dataclass(frozen=True)
class GoalCheck:
    """(C1)'s answer: what to do, and the heading error to turn away when aligning."""

    verdict: GoalVerdict
    heading_error_rad: float = 0.0


def at_rest(v_mps: float, omega_rad_s: float, rest_speed_mps: float, rest_omega_rad_s: float) -> bool:
    """(C1): the robot counts as at rest below both thresholds."""
    return abs(v_mps) < rest_speed_mps and abs(omega_rad_s) < rest_omega_rad_s


def check_goal(
    distance_m: float,
    tolerance_m: float,
    resting: bool,
    aligning: bool,
    heading_error_rad: float | None,
    heading_tolerance_rad: float,
) -> GoalCheck:
    """(C1): ``heading_error_rad`` is wrap(θ_goal − θ), or None when the goal has no heading."""
    if distance_m > tolerance_m or not (aligning or resting):
        return GoalCheck("approach")
    error = 0.0 if heading_error_rad is None else heading_error_rad
    if abs(error) <= heading_tolerance_rad and resting:
        return GoalCheck("reached", error)
    return GoalCheck("align", error)


def heading_error(goal_theta_rad: float | None, theta_rad: float) -> float | None:
    """wrap(θ_goal − θ) for (C1), or None when the goal leaves the heading free."""
    return None if goal_theta_rad is None else wrap_angle(goal_theta_rad - theta_rad)


#: (F3) acts on neighbours within this cone (cos 60°) of the way to go.
SIDE_CONE_COS = 0.5


def neighbour_forces(
    x: float,
    y: float,
    heading_x: float,
    heading_y: float,
    neighbours: np.ndarray,
    robot_radius_m: float,
    k_rep: float,
    q_star_m: float,
    side_gain: float,
    min_clearance_m: float,
) -> tuple[float, float, float]:
    """(F1)–(F3): the push of the other robots of a fleet on this one; (F_x, F_y, nearest clearance d_j).

    ``neighbours`` is an (n, 5) array of (x_j, y_j, vx_j, vy_j, r_j), already extrapolated to now;
    h = (``heading_x``, ``heading_y``) is the unit direction the robot means to go (its attractor's pull).

    (F1) d_j = max(‖p − p_j‖ − r_b − r_j, d_min): the bodies' clearance.
    (F2) F_j = k_n (1/d_j − 1/q_n) / d_j² · n_j for d_j < q_n, n_j = (p − p_j)/‖p − p_j‖: (A3) for a robot.
    (F3) keep right: + s ‖F_j‖ (h_y, −h_x), the right-hand side of the way to go, when p_j is ahead on it
         (h · (p_j − p) > cos 60° ‖p_j − p‖: within 60° of h; wider, a robot keeps circling one that
         stands still instead of passing it), closing in or not: two robots stopped face to face must still step
         aside, or the radial push alone holds them in a symmetric standstill. h is the pull's
         direction, not the heading: a robot that turned aside still knows where it is going.
         Every robot veering to its own right is a side convention that needs no messages: it breaks
         the head-on swap (both step aside the same way) and turns a circle swap into a roundabout.
    """
    if neighbours.size == 0:
        return 0.0, 0.0, math.inf
    dx = x - neighbours[:, 0]
    dy = y - neighbours[:, 1]
    dist = np.hypot(dx, dy)
    clearance = dist - robot_radius_m - neighbours[:, 4]
    nearest = float(np.min(clearance))
    d = np.maximum(clearance, min_clearance_m)
    inside = d < q_star_m
    if not inside.any():
        return 0.0, 0.0, nearest
    d, dx, dy, dist = d[inside], dx[inside], dy[inside], np.maximum(dist[inside], 1e-9)
    magnitude = k_rep * (1.0 / d - 1.0 / q_star_m) / (d * d)
    fx = float(np.dot(magnitude, dx / dist))
    fy = float(np.dot(magnitude, dy / dist))
    if side_gain:
        hx, hy = heading_x, heading_y
        ahead = -(hx * dx + hy * dy) > SIDE_CONE_COS * dist  # p_j − p = −(dx, dy)
        push = side_gain * float(np.sum(magnitude[ahead]))
        fx += push * hy
        fy -= push * hx
    return fx, fy, nearest
