"""The controller: V never increases, saturation keeps the direction, the goal checker latches."""

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apfnav.common.geometry import arc_step
from apfnav.common.messages import DesiredPose, Goal, Odometry
from apfnav.services.lyapunov.core import (
    Controller,
    LyapunovConfig,
    control_law,
    error_state,
    lyapunov_value,
    sampled_control_law,
    scheduled_k1,
)

# Gains that satisfy the conditions of docs/contract/equations.md for driving to a fixed pose at rate 1/τ:
# k1·τ < 1, k2/k1 > 0.2172, k1²·q2·τ < k2.
FIXED_POSE_CASES = [
    (LyapunovConfig(), 0.001),  # production gains, fine step: 1600·0.001 = 1.6 < 10
    (msgspec.structs.replace(LyapunovConfig(), k1=2.0, k2=3.0), 0.02),  # 4·0.02 = 0.08 < 3
    (LyapunovConfig(), 1 / 30),  # a TurtleBot3's 30 Hz odometry: (L6) and (L7) apply
    (LyapunovConfig(), 1 / 20),  # 20 Hz
]


def test_k1_is_scheduled_only_below_the_tuned_rate_and_then_meets_both_discrete_conditions():
    config = LyapunovConfig()
    assert scheduled_k1(config, 0.02) == config.k1 and scheduled_k1(config, 0.001) == config.k1
    for hz in (10, 20, 30, 40):
        tau, k1 = 1 / hz, scheduled_k1(config, 1 / hz)
        assert k1 * tau <= 0.8 + 1e-12 and k1 * k1 * config.q2 * tau < config.k2 and config.k2 / k1 > 0.2172


@pytest.mark.parametrize(
    ("config", "tau"), FIXED_POSE_CASES, ids=["production-1ms", "gentle-20ms", "scheduled-30Hz", "scheduled-20Hz"]
)
@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-2.0, 2.0),
    y=st.floats(-2.0, 2.0),
    theta=st.floats(-math.pi, math.pi),
    theta_des=st.floats(-math.pi, math.pi),
)
def test_lyapunov_value_never_increases_driving_to_a_fixed_pose(config, tau, x, y, theta, theta_des):
    target = (0.0, 0.0, theta_des)
    if math.hypot(x, y) < 0.05:
        x += 0.1
    previous = math.inf
    for _ in range(int(3.0 / tau)):
        out = sampled_control_law(x, y, theta, *target, config, tau)
        d, alpha, psi = error_state(x, y, theta, *target)
        value = lyapunov_value(d, alpha, psi, config.q1, config.q2)
        assert value <= previous + 1e-9 * (1 + previous)
        assert abs(out.v) <= config.v_max_mps + 1e-12 and abs(out.omega) <= config.omega_max_rad_s + 1e-12
        # Saturated by one factor: the command's direction in (v, ω) is the unsaturated law's.
        raw = control_law(x, y, theta, *target, unsaturated(config), scheduled_k1(config, tau))
        assert out.v * raw.omega == pytest.approx(out.omega * raw.v, rel=1e-9, abs=1e-12)
        assert out.v * raw.v >= 0.0 and out.omega * raw.omega >= 0.0
        previous = value
        if d < 1e-4:
            break
        x, y, theta = arc_step(x, y, theta, out.v, out.omega, tau)


def unsaturated(config):
    return msgspec.structs.replace(config, v_max_mps=1e9, omega_max_rad_s=1e9)


def test_saturation_scales_v_and_omega_by_one_common_factor():
    config = LyapunovConfig()
    unsaturated = msgspec.structs.replace(config, v_max_mps=1e9, omega_max_rad_s=1e9)
    raw = control_law(0.0, 0.0, 0.3, 1.0, 0.5, 1.0, unsaturated)
    sat = control_law(0.0, 0.0, 0.3, 1.0, 0.5, 1.0, config)
    scale = min(1.0, config.v_max_mps / abs(raw.v), config.omega_max_rad_s / abs(raw.omega))
    assert scale < 1.0
    assert sat.v == pytest.approx(raw.v * scale)
    assert sat.omega == pytest.approx(raw.omega * scale)


def test_control_law_at_alpha_zero_uses_the_limit_of_sin_alpha_over_alpha():
    out = control_law(0.0, 0.0, 0.0, 0.001, 0.0, 0.5, LyapunovConfig())
    # α = 0, ψ = β − φ_des = −0.5: ω = k1·1·1·(0 + q2·(−0.5)) = −20, then saturated with v.
    assert out.alpha == 0.0
    assert out.omega < 0
    assert out.v > 0


def odom(x, y, theta=0.0, v=0.0, omega=0.0, stamp=0.0):
    return Odometry(stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega)


def desired_at(o, stalled=False):
    return DesiredPose(stamp=o.stamp, x=o.x, y=o.y, theta=o.theta, stalled=stalled)


def test_goal_is_reached_only_at_rest_within_tolerance_and_then_latched():
    controller = Controller()
    controller.set_goal(Goal(x=1.0, y=1.0, tolerance_m=0.05))
    moving = odom(1.01, 1.0, v=0.05)
    assert controller.command(moving, desired_at(moving)).state == "tracking"
    far = odom(1.2, 1.0)
    assert controller.command(far, desired_at(far)).state == "tracking"
    resting = odom(1.01, 1.0)
    reached = controller.command(resting, desired_at(resting))
    assert (reached.state, reached.v, reached.omega) == ("goal_reached", 0.0, 0.0)
    drifted = odom(1.3, 1.0, v=0.1)
    assert controller.command(drifted, desired_at(drifted)).state == "goal_reached"


def test_a_final_heading_is_turned_to_in_place_before_the_goal_counts_as_reached():
    controller = Controller()
    controller.set_goal(Goal(x=1.0, y=1.0, theta=1.0))
    resting = odom(1.0, 1.0, theta=0.0)
    turning = controller.command(resting, desired_at(resting))
    assert turning.state == "tracking" and turning.v == 0.0 and turning.omega > 0
    aligned = odom(1.0, 1.0, theta=1.0)
    assert controller.command(aligned, desired_at(aligned)).state == "goal_reached"


def test_a_stalled_planner_stops_the_robot():
    controller = Controller()
    controller.set_goal(Goal(x=3.0, y=1.0))
    o = odom(1.0, 1.0, v=0.2)
    twist = controller.command(o, DesiredPose(stamp=0.0, x=1.1, y=1.0, theta=0.0, stalled=True))
    assert (twist.state, twist.v, twist.omega) == ("stalled", 0.0, 0.0)


def test_without_a_goal_the_controller_commands_nothing():
    o = odom(0.0, 0.0)
    twist = Controller().command(o, DesiredPose(stamp=0.0, x=1.0, y=0.0, theta=0.0))
    assert (twist.state, twist.v, twist.omega) == ("waiting", 0.0, 0.0)


def monitor_with_one_circle():
    from apfnav.common.messages import ObstacleMap, Workspace
    from apfnav.services.lyapunov.core import CollisionMonitor

    monitor = CollisionMonitor(stop_distance_m=0.05, robot_radius_m=0.2)
    monitor.set_obstacle_map(ObstacleMap(workspace=Workspace(0.0, 10.0, 0.0, 10.0), xs=[5.0], ys=[5.0], radii=[0.5]))
    return monitor


def test_collision_monitor_refuses_to_drive_into_a_close_obstacle_but_lets_the_robot_back_off():
    monitor = monitor_with_one_circle()
    x = 5.0 - 0.5 - 0.2 - 0.04  # 4 cm clearance, facing the circle (+x)
    assert monitor.blocks(x, 5.0, 0.0, 0.2)
    assert not monitor.blocks(x, 5.0, 0.0, -0.2)  # reversing away
    assert not monitor.blocks(x, 5.0, math.pi, 0.2)  # facing away
    assert not monitor.blocks(x - 0.02, 5.0, 0.0, 0.2)  # 6 cm: outside the stop zone


def test_collision_monitor_also_guards_the_walls():
    monitor = monitor_with_one_circle()
    assert monitor.blocks(0.23, 2.0, math.pi, 0.1)  # 3 cm from the x_min wall, driving towards it
    assert not monitor.blocks(0.23, 2.0, 0.0, 0.1)


def test_controller_zeroes_v_but_keeps_turning_when_the_monitor_vetoes():
    controller = Controller(monitor=monitor_with_one_circle())
    controller.set_goal(Goal(x=9.0, y=5.0))
    o = odom(5.0 - 0.74, 5.0, theta=0.0)
    twist = controller.command(o, DesiredPose(stamp=0.0, x=o.x + 0.01, y=5.003, theta=0.3))
    assert twist.safety_stop and twist.v == 0.0 and twist.omega != 0.0 and twist.state == "tracking"


def test_the_monitor_keeps_a_fleet_s_other_robot_out_of_the_stop_zone_from_the_map_alone():
    import numpy as np

    from apfnav.common.messages import ObstacleMap, Workspace
    from apfnav.services.lyapunov.core import CollisionMonitor

    # A map with nothing on it (no scan either): only the fleet table knows the other robot.
    monitor = CollisionMonitor(stop_distance_m=0.05, robot_radius_m=0.22)
    monitor.set_obstacle_map(ObstacleMap(workspace=Workspace(0.0, 10.0, 0.0, 10.0)))
    ahead = np.array([[5.0, 5.0, -0.1, 0.0, 0.22]])  # (x, y, vx, vy, radius), coming our way
    x = 5.0 - 0.44 - 0.03  # 3 cm between the bodies, facing it
    assert monitor.blocks(x, 5.0, 0.0, 0.2, ahead)
    assert not monitor.blocks(x, 5.0, 0.0, 0.2)  # the map alone does not see it
    assert not monitor.blocks(x, 5.0, math.pi, 0.2, ahead)  # driving away
    assert not monitor.blocks(x - 0.03, 5.0, 0.0, 0.2, ahead)  # 6 cm: outside the stop zone
    controller = Controller(monitor=monitor, neighbours=lambda _odom, _reach: ahead)
    controller.set_goal(Goal(x=9.0, y=5.0))
    o = odom(x, 5.0, theta=0.0)
    twist = controller.command(o, DesiredPose(stamp=0.0, x=o.x + 0.01, y=5.0, theta=0.0))
    assert twist.safety_stop and twist.v == 0.0


def test_the_monitor_will_not_drive_into_a_tracked_mover_s_way_but_lets_it_pass_or_the_robot_leave():
    """(M1): a mover 0.8 m ahead coming at 0.3 m/s is met within 1 s driving at it: refused; standing still
    is the monitor's to allow (v = 0), and so are backing away and a mover that walks away."""
    import numpy as np

    from apfnav.services.lyapunov.core import CollisionMonitor, time_to_contact

    monitor = CollisionMonitor(stop_distance_m=0.05, robot_radius_m=0.22)
    coming = np.array([[1.0, 0.0, -0.3, 0.0, 0.25]])
    assert time_to_contact(np.array([-1.0]), np.array([0.0]), 0.56, 0.0, np.array([0.52]))[0] == pytest.approx(
        0.48 / 0.56
    )
    assert monitor.blocks(0.0, 0.0, 0.0, 0.26, movers=coming)
    assert not monitor.blocks(0.0, 0.0, 0.0, -0.1, movers=coming)  # backing away: met later than at rest
    assert not monitor.blocks(0.0, 0.0, math.pi / 2, 0.26, movers=coming)  # stepping out of its way
    leaving = np.array([[1.0, 0.0, 0.3, 0.0, 0.25]])
    assert not monitor.blocks(0.0, 0.0, 0.0, 0.2, movers=leaving)  # never met
    far = np.array([[3.0, 0.0, -0.3, 0.0, 0.25]])
    assert not monitor.blocks(0.0, 0.0, 0.0, 0.26, movers=far)  # met, but not within 1 s


def test_the_controller_carries_the_planner_s_tracks_forward_to_the_odometry():
    """(M1) in the controller: tracks stamped at a scan are moved on at constant velocity to each odometry;
    a mover that will be in the way by then stops the robot, and a new episode forgets the tracks."""
    from apfnav.common.messages import TrackedMover, Tracks
    from apfnav.services.lyapunov.core import CollisionMonitor

    controller = Controller(monitor=CollisionMonitor(stop_distance_m=0.05, robot_radius_m=0.22))
    controller.set_goal(Goal(x=9.0, y=0.0))
    mover = TrackedMover(id=1, x=3.0, y=0.0, vx=-1.0, vy=0.0, radius=0.25, covariance=[0.0] * 16)
    controller.set_movers(Tracks(stamp=0.0, tracks=[mover]))
    early, late = odom(0.0, 0.0), odom(0.0, 0.0, stamp=2.0)

    def ahead(o):
        return DesiredPose(stamp=o.stamp, x=o.x + 0.05, y=o.y, theta=0.0)

    assert not controller.command(early, ahead(early)).safety_stop  # 3 m off: met in 2.4 s
    assert controller.command(late, ahead(late)).safety_stop  # by 2 s it is 1 m off
    controller.set_movers(None)
    assert not controller.command(late, ahead(late)).safety_stop


def test_a_new_episode_clears_a_latched_goal_reached():
    controller = Controller()
    controller.set_goal(Goal(x=1.0, y=1.0))
    resting = odom(1.0, 1.0)
    assert controller.command(resting, desired_at(resting)).state == "goal_reached"
    controller.new_episode()
    start = odom(0.0, 0.0)
    assert controller.command(start, DesiredPose(stamp=0.0, x=0.01, y=0.0, theta=0.0)).state == "tracking"
