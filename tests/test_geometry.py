"""The shared geometry (G1)–(G4) and the goal checker (C1): each named function against its definition."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from apfnav.common.field import at_rest, check_goal, goal_factor, heading_error, point_mass_step
from apfnav.common.geometry import (
    approaching_bounds,
    bounds_clearance,
    circle_clearances,
    segment_clearances,
    wrap_angle,
)
from apfnav.common.messages import Workspace

coordinate = st.floats(-5.0, 5.0)
WS = Workspace(0.0, 5.5, 0.0, 5.0)


@settings(max_examples=200, deadline=None)
@given(x=coordinate, y=coordinate, cx=coordinate, cy=coordinate, r=st.floats(0.05, 1.0))
def test_circle_clearance_is_the_distance_to_the_grown_circle_and_the_normal_points_at_the_robot(x, y, cx, cy, r):
    d, nx, ny = circle_clearances(np.array([x - cx]), np.array([y - cy]), np.array([r + 0.2]))
    distance = math.hypot(x - cx, y - cy)
    assert d[0] == pytest.approx(distance - r - 0.2, abs=1e-12)
    if distance > 1e-9:
        assert (nx[0], ny[0]) == (pytest.approx((x - cx) / distance), pytest.approx((y - cy) / distance))


def brute_force_segment_distance(x, y, x1, y1, x2, y2, samples=20001):
    t = np.linspace(0.0, 1.0, samples)
    return float(np.min(np.hypot(x - (x1 + t * (x2 - x1)), y - (y1 + t * (y2 - y1)))))


@settings(max_examples=150, deadline=None)
@given(x=coordinate, y=coordinate, x1=coordinate, y1=coordinate, x2=coordinate, y2=coordinate)
def test_segment_clearance_is_the_distance_to_the_nearest_point_of_the_segment(x, y, x1, y1, x2, y2):
    length = math.hypot(x2 - x1, y2 - y1)
    # A wall shorter than 1 µm is refused by the scenario parser; (G2) guards its division for such a
    # segment by measuring from the first end, off by up to its length (hypothesis found 1.4e-9 m).
    assume(length >= 1e-6)
    d, nx, ny = segment_clearances(x, y, np.array([x1]), np.array([y1]), np.array([x2]), np.array([y2]), 0.22)
    # Sampling the segment bounds the error by half a sample spacing.
    assert d[0] + 0.22 == pytest.approx(brute_force_segment_distance(x, y, x1, y1, x2, y2), abs=length / 20000 + 1e-9)
    if d[0] + 0.22 > 1e-6:
        assert math.hypot(nx[0], ny[0]) == pytest.approx(1.0)
        # Stepping along the normal increases the distance: it points away from the wall.
        d2, _, _ = segment_clearances(
            x + 1e-3 * nx[0], y + 1e-3 * ny[0], np.array([x1]), np.array([y1]), np.array([x2]), np.array([y2]), 0.22
        )
        assert d2[0] > d[0]


def test_segment_clearance_of_many_walls_at_once_and_a_zero_length_wall():
    x1, y1 = np.array([0.0, 2.0, 1.0]), np.array([1.0, 0.0, 1.0])
    x2, y2 = np.array([4.0, 2.0, 1.0]), np.array([1.0, 3.0, 1.0])  # horizontal, vertical, a point
    d, _, _ = segment_clearances(1.0, 2.0, x1, y1, x2, y2, 0.0)
    assert d == pytest.approx([1.0, 1.0, 1.0])
    d, _, _ = segment_clearances(5.0, 1.0, x1, y1, x2, y2, 0.5)  # past the first wall's end
    assert d == pytest.approx([0.5, 2.5, 3.5])


def test_bounds_clearance_and_approach():
    assert bounds_clearance(1.0, 2.5, WS, 0.2) == pytest.approx(0.8)
    assert bounds_clearance(-0.1, 2.5, WS, 0.2) == pytest.approx(-0.3)
    assert approaching_bounds(0.25, 2.5, -1.0, 0.0, WS, 0.2, 0.1)  # 5 cm from x_min, heading at it
    assert not approaching_bounds(0.25, 2.5, 1.0, 0.0, WS, 0.2, 0.1)  # heading away
    assert not approaching_bounds(2.0, 2.5, -1.0, 0.0, WS, 0.2, 0.1)  # far from it


@given(angle=st.floats(-100.0, 100.0))
def test_wrap_angle_lands_in_minus_pi_to_pi_and_keeps_the_direction(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi <= wrapped < math.pi
    assert (math.cos(wrapped), math.sin(wrapped)) == (
        pytest.approx(math.cos(angle), abs=1e-9),
        pytest.approx(math.sin(angle), abs=1e-9),
    )


def test_goal_factor_and_its_derivative():
    f, f_prime = goal_factor(0.5, 3.0, 2.0)
    assert f == pytest.approx(0.25**3)
    h = 1e-6
    assert f_prime == pytest.approx((goal_factor(0.5 + h, 3.0, 2.0)[0] - goal_factor(0.5 - h, 3.0, 2.0)[0]) / (2 * h))
    assert goal_factor(2.5, 3.0, 2.0) == (1.0, 0.0)


def test_point_mass_step_is_capped_at_v_cap():
    x, y = point_mass_step(0.0, 0.0, 0.0, 300.0, 400.0, 1.8, 0.02, 0.325)
    assert math.hypot(x, y) == pytest.approx(0.325 * 0.02)
    assert math.atan2(y, x) == pytest.approx(math.atan2(400.0, 300.0))


@pytest.mark.parametrize(
    ("distance", "resting", "aligning", "error", "verdict"),
    [
        (0.10, True, False, None, "approach"),  # outside the tolerance
        (0.01, False, False, None, "approach"),  # inside, still moving: not yet
        (0.01, True, False, None, "reached"),  # inside, at rest, no heading asked
        (0.01, True, False, 0.5, "align"),  # inside, at rest, facing the wrong way
        (0.01, False, True, 0.5, "align"),  # turning in place is not "moving": keep aligning
        (0.01, True, True, 0.01, "reached"),  # aligned within 0.05 rad and at rest
    ],
)
def test_goal_checker(distance, resting, aligning, error, verdict):
    assert check_goal(distance, 0.05, resting, aligning, error, 0.05).verdict == verdict


def test_rest_and_heading_error():
    assert at_rest(0.001, 0.01, 0.002, 0.05) and not at_rest(0.003, 0.0, 0.002, 0.05)
    assert heading_error(None, 1.0) is None
    assert heading_error(-3.0, 3.0) == pytest.approx(wrap_angle(-6.0))
