"""The APF core: the field is −∇U, the remedies do what docs/contract/equations.md says, the step is eqs. 21–27."""

import math

import msgspec
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from apfnav.common.field import period_from_stamps
from apfnav.common.messages import Goal, Odometry
from apfnav.common.obstacles import Layer, Obstacles
from apfnav.services.apf.core import ApfConfig, ApfPlanner, StallDetector

GOAL = Goal(x=4.0, y=4.5)
circles = st.lists(st.tuples(st.floats(0.0, 5.0), st.floats(0.0, 5.0), st.floats(0.05, 0.6)), min_size=1, max_size=8)


def planner_with(obstacles, config=None, goal=GOAL):
    planner = ApfPlanner(config or ApfConfig())
    xs, ys, rs = (np.array(v, dtype=float) for v in zip(*obstacles, strict=True)) if obstacles else (np.empty(0),) * 3
    planner.set_obstacles(Obstacles.of_circles(xs, ys, rs, planner.config.robot_radius_m))
    planner.set_goal(goal)
    return planner


def numerical_gradient(planner, x, y, h=1e-6):
    return (
        (planner.potential(x + h, y) - planner.potential(x - h, y)) / (2 * h),
        (planner.potential(x, y + h) - planner.potential(x, y - h)) / (2 * h),
    )


@settings(max_examples=300, deadline=None)
@given(obstacles=circles, x=st.floats(0.0, 5.5), y=st.floats(0.0, 5.0), goal_factor=st.booleans())
def test_force_is_minus_gradient_of_the_potential(obstacles, x, y, goal_factor):
    config = msgspec.structs.replace(ApfConfig(), vortex_gain=0.0, goal_factor=goal_factor)
    planner = planner_with(obstacles, config)
    r_b = config.robot_radius_m
    clearances = [math.hypot(x - cx, y - cy) - r - r_b for cx, cy, r in obstacles]
    assume(min(clearances) > 0.02)  # away from the 1 mm clamp, where U is not smooth
    rho = math.hypot(x - GOAL.x, y - GOAL.y)
    assume(rho > 1e-3 and abs(rho - config.goal_factor_rho_ref_m) > 1e-4)  # f(ρ) has a kink at ρ_ref
    gx, gy = numerical_gradient(planner, x, y)
    fx, fy = planner.forces(x, y).net
    scale = 1.0 + math.hypot(fx, fy)
    assert math.hypot(fx + gx, fy + gy) <= 1e-4 * scale


def loop_reference_forces(obstacles, x, y, config, goal=GOAL):
    """docs/contract/equations.md's equations one obstacle at a time: an independent check of the numpy code."""
    ex, ey = x - goal.x, y - goal.y
    rho = math.hypot(ex, ey)
    f, f_prime = 1.0, 0.0
    n, rho_ref = config.goal_factor_n, config.goal_factor_rho_ref_m
    if config.goal_factor and rho < rho_ref:
        # f(ρ) = (ρ/ρ_ref)^n, f′(ρ) = n ρ^(n−1) / ρ_ref^n
        f = (rho / rho_ref) ** n
        f_prime = n * rho ** (n - 1) / rho_ref**n
    fx, fy = -config.k_att * ex, -config.k_att * ey
    for cx, cy, r in obstacles:
        dist = math.hypot(x - cx, y - cy)
        d = max(dist - r - config.robot_radius_m, config.min_clearance_m)
        if d >= config.q_star_m:
            continue
        nx, ny = (x - cx) / dist, (y - cy) / dist
        mag = f * config.k_rep * (1 / d - 1 / config.q_star_m) / d**2
        fx, fy = fx + mag * nx, fy + mag * ny
        pull = 0.5 * config.k_rep * (1 / d - 1 / config.q_star_m) ** 2 * f_prime
        fx, fy = fx + pull * (-ex) / rho, fy + pull * (-ey) / rho
        tx, ty = -ny, nx
        if tx * -ex + ty * -ey < 0:
            tx, ty = -tx, -ty
        fx, fy = fx + config.vortex_gain * mag * tx, fy + config.vortex_gain * mag * ty
    return fx, fy


@settings(max_examples=200, deadline=None)
@given(
    obstacles=circles,
    x=st.floats(0.0, 5.5),
    y=st.floats(0.0, 5.0),
    n=st.sampled_from([1.0, 2.0, 3.0]),
    rho_ref=st.floats(0.5, 3.0),
)
def test_vectorised_field_matches_the_equations_obstacle_by_obstacle(obstacles, x, y, n, rho_ref):
    assume(all(math.hypot(x - cx, y - cy) > 1e-6 for cx, cy, _ in obstacles))
    assume(math.hypot(x - GOAL.x, y - GOAL.y) > 1e-6)
    # n and ρ_ref away from 2 and 1 m: with those, ρ_ref^n and ρ_ref^2 would agree by accident.
    config = ApfConfig(goal_factor_n=n, goal_factor_rho_ref_m=rho_ref)
    fx, fy = planner_with(obstacles, config).forces(x, y).net
    rx, ry = loop_reference_forces(obstacles, x, y, config)
    # Opposing obstacles cancel: round-off scales with the largest term, not with the sum.
    terms = [abs(v) for o in obstacles for v in loop_reference_forces([o], x, y, config)]
    tolerance = 1e-9 * (1.0 + max(terms))
    assert fx == pytest.approx(rx, rel=1e-9, abs=tolerance)
    assert fy == pytest.approx(ry, rel=1e-9, abs=tolerance)


def test_vortex_is_tangential_and_turns_towards_the_goal_side():
    # Obstacle at the origin, robot to its left (-x), goal up and to the right.
    config = msgspec.structs.replace(ApfConfig(), goal_factor=False)
    plain = planner_with([(0.0, 0.0, 0.3)], config.without_remedies(), Goal(x=2.0, y=2.0))
    vortex = planner_with([(0.0, 0.0, 0.3)], config, Goal(x=2.0, y=2.0))
    x, y = -0.7, 0.0
    px, py = plain.forces(x, y).repulsive
    vx, vy = vortex.forces(x, y).repulsive
    tangential = (vx - px, vy - py)
    assert abs(tangential[0]) < 1e-12  # normal is along x: the vortex adds only y
    assert tangential[1] > 0  # towards the goal's side (+y)
    assert math.hypot(*tangential) == pytest.approx(0.3 * math.hypot(px, py))


def test_goal_factor_removes_the_repulsion_at_the_goal():
    goal = Goal(x=3.8, y=3.0)  # 0.1 m body clearance from the obstacle, inside q*
    plain = planner_with([(3.0, 3.0, 0.5)], ApfConfig().without_remedies(), goal)
    remedied = planner_with([(3.0, 3.0, 0.5)], ApfConfig(vortex_gain=0.0), goal)
    assert math.hypot(*plain.forces(goal.x, goal.y).net) > 1.0  # plain Khatib pushes the robot off its goal
    assert math.hypot(*remedied.forces(goal.x, goal.y).net) < 1e-9


@pytest.mark.parametrize("angle", np.linspace(-math.pi + 0.1, math.pi - 0.1, 9))
def test_desired_heading_is_atan2_of_the_force_in_every_quadrant(angle):
    planner = planner_with([], ApfConfig(), Goal(x=math.cos(angle), y=math.sin(angle)))
    desired = planner.step(Odometry(stamp=0.0, x=0.0, y=0.0, theta=0.0))
    assert desired.theta == pytest.approx(angle)


def test_point_mass_step_follows_equations_21_to_27_and_is_capped():
    config = ApfConfig()
    planner = planner_with([], config, Goal(x=10.0, y=0.0))
    first = planner.step(Odometry(stamp=0.0, x=0.0, y=0.0, theta=0.0, v=0.0))
    # V = 0·F̂ + (F/m)τ with F = 200 N: 200/1.8·0.02 = 2.2 m/s, capped at v_cap.
    assert first.x == pytest.approx(config.v_cap_mps * config.nominal_period_s)
    slow = planner_with([], config, Goal(x=0.1, y=0.0))
    step = slow.step(Odometry(stamp=0.0, x=0.0, y=0.0, theta=0.0, v=0.05))
    expected_speed = 0.05 + 20 * 0.1 / 1.8 * 0.02
    assert step.x == pytest.approx(expected_speed * 0.02)


def test_period_comes_from_odometry_stamps_not_the_wall_clock():
    assert period_from_stamps(1.00, 1.04, 0.02, 5.0) == pytest.approx(0.04)
    assert period_from_stamps(1.00, 5.00, 0.02, 5.0) == pytest.approx(0.1)  # a gap is capped at 5 periods
    assert period_from_stamps(1.00, 0.50, 0.02, 5.0) == 0.02  # backwards: nominal
    assert period_from_stamps(None, 0.50, 0.02, 5.0) == 0.02  # no previous stamp: nominal
    # And the planner uses it: the step from a stopped robot is (F/m) τ², τ the stamp difference.
    config = ApfConfig()
    planner = planner_with([], config, Goal(x=0.1, y=0.0))
    planner.step(Odometry(stamp=1.00, x=0.0, y=0.0, theta=0.0))
    step = planner.step(Odometry(stamp=1.04, x=0.0, y=0.0, theta=0.0))
    assert step.x == pytest.approx(config.k_att * 0.1 / config.mass_kg * 0.04**2)


def test_a_resent_odometry_gets_the_identical_answer():
    planner = planner_with([(2.5, 2.75, 0.5)])
    odom = Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0)
    first = planner.step(odom)
    again = planner.step(odom)
    assert again is first


def test_hundred_thousand_obstacles_give_the_field_of_the_equations():
    rng = np.random.default_rng(1)
    n = 100_000
    xs, ys, rs = rng.uniform(0, 100, n), rng.uniform(0, 100, n), rng.uniform(0.05, 0.2, n)
    planner = ApfPlanner()
    planner.set_obstacles(Obstacles.of_circles(xs, ys, rs, planner.config.robot_radius_m))
    goal = Goal(x=50.0, y=50.0)
    planner.set_goal(goal)
    x, y = 10.0, 10.0
    # At this density a few circles lie within q*: the preselection must find exactly those.
    in_reach = [(cx, cy, r) for cx, cy, r in zip(xs, ys, rs, strict=True) if math.hypot(x - cx, y - cy) < r + 0.72]
    assert len(in_reach) >= 1
    fx, fy = planner.forces(x, y).net
    rx, ry = loop_reference_forces(list(zip(xs, ys, rs, strict=True)), x, y, planner.config, goal)
    assert (fx, fy) == (pytest.approx(rx, rel=1e-9), pytest.approx(ry, rel=1e-9))
    assert (fx, fy) != pytest.approx(loop_reference_forces([], x, y, planner.config, goal))


def test_stall_is_reported_after_the_window_without_progress_and_not_before():
    detector = StallDetector(window_s=8.0, progress_m=0.02, tolerance_m=0.05)
    t, distance = 0.0, 2.0
    while t < 7.9:
        assert not detector.update(t, distance)
        t += 0.02
        distance -= 0.00002  # 0.8 cm in 8 s: less than the 2 cm that counts as progress
    assert detector.update(8.02, distance)


def test_steady_progress_is_not_a_stall():
    detector = StallDetector(window_s=8.0, progress_m=0.02, tolerance_m=0.05)
    assert not any(detector.update(k * 0.02, 3.0 - 0.005 * k) for k in range(590))


def test_backward_odometry_stamps_are_refused_but_a_restart_at_zero_is_accepted():
    from apfnav.common.codec import InvalidMessageError

    planner = planner_with([(2.5, 2.75, 0.5)])
    planner.step(Odometry(stamp=10.0, x=1.0, y=1.0, theta=0.0))
    with pytest.raises(InvalidMessageError, match="older"):
        planner.step(Odometry(stamp=9.98, x=1.0, y=1.0, theta=0.0))
    restarted = planner.step(Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0))
    fresh = planner_with([(2.5, 2.75, 0.5)]).step(Odometry(stamp=0.0, x=1.0, y=1.0, theta=0.0))
    assert restarted == fresh  # a new episode: nominal τ, the stall detector forgotten


@pytest.mark.parametrize(("n", "rho_ref"), [(1.0, 1.5), (3.0, 2.0), (2.0, 0.7)])
def test_goal_factor_pull_follows_the_derivative_of_f_for_any_exponent(n, rho_ref):
    # Robot 0.5 m from the goal (inside ρ_ref), an obstacle 0.1 m from its body (inside q*).
    config = ApfConfig(goal_factor_n=n, goal_factor_rho_ref_m=rho_ref, vortex_gain=0.0)
    obstacles = [(3.6, 4.5, 0.18)]
    x, y = 4.0, 4.5 - 0.5
    fx, fy = planner_with(obstacles, config).forces(x, y).net
    assert (fx, fy) == (
        pytest.approx(loop_reference_forces(obstacles, x, y, config)[0], rel=1e-12),
        pytest.approx(loop_reference_forces(obstacles, x, y, config)[1], rel=1e-12),
    )


def test_the_smooth_profiles_repulsion_balances_its_pull_at_about_a_fifth_of_a_metre():
    """README: k_rep = 0.3 and q* = 0.6 m meet the 20 N conic pull head-on at 0.21 m of clearance."""
    from apfnav.services.apf.core import balancing_clearance_m, smooth_apf_config

    cfg = smooth_apf_config()
    d = balancing_clearance_m(cfg.k_att * cfg.conic_radius_m, cfg.k_rep, cfg.q_star_m)
    assert cfg.k_rep * (1 / d - 1 / cfg.q_star_m) / d**2 == pytest.approx(20.0, rel=1e-6)
    assert 0.21 < d < 0.22


@settings(max_examples=300, deadline=None)
@given(st.floats(-200, 200), st.floats(-200, 200), st.floats(-30, 30), st.floats(-30, 30), st.floats(0.05, 1.0))
def test_route_hold_keeps_a_share_of_the_pull_and_leaves_the_sideways_push(rep_x, rep_y, att_x, att_y, kappa):
    """(A8): F·â ≥ κ‖F_att‖ afterwards; only the component along â changes, and only when it was below."""
    from apfnav.common.field import route_hold

    pull = math.hypot(att_x, att_y)
    assume(pull > 1e-3)
    ux, uy = att_x / pull, att_y / pull
    held_x, held_y = route_hold(rep_x, rep_y, att_x, att_y, kappa)
    along_before = (att_x + rep_x) * ux + (att_y + rep_y) * uy
    along = (att_x + held_x) * ux + (att_y + held_y) * uy
    assert along >= kappa * pull - 1e-9 * (1 + abs(rep_x) + abs(rep_y))
    assert held_x * -uy + held_y * ux == pytest.approx(
        rep_x * -uy + rep_y * ux, abs=1e-9 * (1 + abs(rep_x) + abs(rep_y))
    )
    if along_before >= kappa * pull:  # unchanged, up to the rounding of the two ways of summing along â
        assert (held_x, held_y) == pytest.approx((rep_x, rep_y), abs=1e-9 * (1 + abs(rep_x) + abs(rep_y)))


def test_towards_a_sub_goal_a_gap_s_balanced_push_is_held_but_a_mover_s_is_not():
    """Two posts the body fits between: where their push cancels the pull without (A8), a quarter of
    the pull still drives on towards the sub-goal with it. A mover in the way keeps its whole push."""
    from apfnav.services.apf.core import smooth_apf_config
    from apfnav.services.apf.route import Attractor

    cfg = smooth_apf_config()
    subgoal = Attractor(x=2.0, y=0.0, is_subgoal=True, distance_to_go_m=2.0)
    posts = Obstacles.of_circles(
        np.array([0.3, 0.3]), np.array([-0.42, 0.42]), np.array([0.1, 0.1]), cfg.robot_radius_m
    )
    unheld = ApfPlanner(msgspec.structs.replace(cfg, route_hold=None))
    held = ApfPlanner(cfg)
    for planner in (unheld, held):
        planner.set_goal(Goal(x=5.0, y=0.0))
        planner.set_obstacles(posts)
    lo, hi = -0.4, 0.05  # the pull wins at lo, the posts' push at hi (0.1 m of room each side): a balance between
    assert unheld.forces(lo, 0.0, subgoal).net[0] > 0.0 > unheld.forces(hi, 0.0, subgoal).net[0]
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if unheld.forces(mid, 0.0, subgoal).net[0] > 0.0 else (lo, mid)
    assert unheld.forces(lo, 0.0, subgoal).net[0] == pytest.approx(0.0, abs=1e-6)  # a stall without (A8)
    assert held.forces(lo, 0.0, subgoal).net[0] == pytest.approx(cfg.route_hold * 20.0)
    assert held.forces(lo, 0.0).net == unheld.forces(lo, 0.0).net  # towards the goal itself nothing is held

    mover = Obstacles.none(cfg.robot_radius_m).with_layer(
        Layer(np.array([0.6]), np.array([0.0]), np.array([0.2]), np.array([True]))
    )
    for planner in (unheld, held):
        planner.set_obstacles(mover)
    assert held.forces(0.0, 0.0, subgoal).net == unheld.forces(0.0, 0.0, subgoal).net
    assert held.forces(0.0, 0.0, subgoal).net[0] < 0.0  # the mover pushes back harder than the pull
