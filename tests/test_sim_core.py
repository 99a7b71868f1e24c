"""The sim core: exact arc integration, Waffle Pi limits, watchdog, collisions."""

import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apfnav.common.geometry import arc_step
from apfnav.common.messages import Twist
from apfnav.common.scenario import load_scenario
from apfnav.services.sim.core import SimConfig, WaffleSim


@given(
    theta=st.floats(-math.pi, math.pi),
    v=st.floats(-0.5, 0.5),
    omega=st.floats(-2.0, 2.0).filter(lambda w: abs(w) > 1e-3),
    dt=st.floats(0.001, 1.0),
)
def test_arc_step_matches_the_closed_form_circle(theta, v, omega, dt):
    x, y, th = arc_step(0.0, 0.0, theta, v, omega, dt)
    # Closed form: x = (v/ω)(sin(θ+ωt) − sin θ), y = −(v/ω)(cos(θ+ωt) − cos θ).
    assert x == pytest.approx(v / omega * (math.sin(theta + omega * dt) - math.sin(theta)), abs=1e-12)
    assert y == pytest.approx(-v / omega * (math.cos(theta + omega * dt) - math.cos(theta)), abs=1e-12)
    assert th == pytest.approx(theta + omega * dt)


@given(theta=st.floats(-math.pi, math.pi), v=st.floats(-0.5, 0.5), omega=st.floats(-1e-7, 1e-7))
def test_arc_step_is_a_straight_line_when_not_turning(theta, v, omega):
    x, y, _ = arc_step(1.0, 2.0, theta, v, omega, 0.5)
    # A heading change of ω·dt ≤ 5e-8 rad moves the end point sideways by < 1e-8 m.
    assert x == pytest.approx(1.0 + 0.5 * v * math.cos(theta), abs=2e-8)
    assert y == pytest.approx(2.0 + 0.5 * v * math.sin(theta), abs=2e-8)


@given(v=st.floats(-0.5, 0.5), omega=st.floats(-2.0, 2.0), dt=st.floats(0.001, 0.5))
def test_two_half_steps_equal_one_step(v, omega, dt):
    half = arc_step(*arc_step(0.3, -0.2, 0.7, v, omega, dt / 2), v, omega, dt / 2)
    assert half == pytest.approx(arc_step(0.3, -0.2, 0.7, v, omega, dt), abs=1e-12)


def sim_for(name="paper_no_obstacle", **config):
    return WaffleSim(load_scenario(name), SimConfig(**config))


def test_commands_are_limited_to_the_waffle_pi_maxima():
    sim = sim_for(linear_accel_max_mps2=None)
    sim.accept_command(Twist(stamp=0.0, v=5.0, omega=-9.0))
    sim.step()
    assert (sim.state.v, sim.state.omega) == (0.26, -1.82)


def test_linear_acceleration_is_limited():
    sim = sim_for(linear_accel_max_mps2=1.0)
    sim.accept_command(Twist(stamp=0.0, v=0.26, omega=0.0))
    speeds = []
    for _ in range(20):
        sim.step()
        speeds.append(sim.state.v)
    assert speeds[0] == pytest.approx(0.02)
    assert speeds[12] == pytest.approx(0.26)


def test_watchdog_stops_the_robot_after_half_a_second_without_commands():
    sim = sim_for(linear_accel_max_mps2=None)
    sim.accept_command(Twist(stamp=0.0, v=0.2, omega=0.0))
    for _ in range(25):  # 0.5 s: the command is still in force
        sim.step()
    assert sim.state.v == 0.2
    sim.step()
    assert sim.state.v == 0.0


def test_a_late_command_stops_the_robot_half_a_second_after_the_odometry_it_answers():
    sim = sim_for(linear_accel_max_mps2=None)
    for _ in range(15):  # 0.3 s of sim time
        sim.step()
    sim.accept_command(Twist(stamp=0.0, v=0.2, omega=0.0))  # answers odometry 0, arriving 0.3 s late
    for _ in range(10):  # in force until 0.5 s, not until 0.8 s
        sim.step()
        assert sim.state.v == 0.2
    sim.step()
    assert sim.state.v == 0.0 and sim.expired_commands == 0
    sim.accept_command(Twist(stamp=0.0, v=0.2, omega=0.0))  # 0.52 s late: out of force on arrival
    sim.step()
    assert sim.state.v == 0.0 and sim.expired_commands == 1
    sim.accept_command(Twist(stamp=sim.stamp, v=0.2, omega=0.0))  # a fresh one drives again
    sim.step()
    assert sim.state.v == 0.2


def test_a_collision_stops_the_robot_at_contact_and_is_counted():
    scenario = load_scenario("paper_obstacle")
    start = msgspec.structs.replace(scenario.start, x=1.7, y=2.75, theta=0.0)  # facing the sphere
    sim = WaffleSim(msgspec.structs.replace(scenario, start=start), SimConfig(linear_accel_max_mps2=None))
    collided = False
    for _ in range(200):
        sim.accept_command(Twist(stamp=sim.stamp, v=0.26, omega=0.0))
        collided = sim.step().collided
        if collided:
            break
    assert collided and sim.collisions == 1
    assert sim.state.v == 0.0
    assert sim.clearances(sim.state.x, sim.state.y, sim.stamp).circles >= 0.0  # stopped outside the obstacle


def test_stamps_are_exact_multiples_of_the_period():
    sim = sim_for()
    for _ in range(1000):
        sim.step()
    assert sim.stamp == 1000 * 0.02


def _mover_towards_start(robot_v: float) -> WaffleSim:
    """crossing_mover with one mover walking at 0.3 m/s straight at the robot's start, head on."""
    scenario = load_scenario("crossing_mover")
    s = msgspec.structs.replace(scenario.start, x=3.0, theta=0.0)
    mover = msgspec.structs.replace(
        scenario.movers[0], x=s.x + 1.0, y=s.y, vx=-0.3, vy=0.0, waypoints=None, speed=None, radius=0.2
    )
    scenario = msgspec.structs.replace(scenario, start=s, movers=[mover])
    sim = WaffleSim(scenario, SimConfig(linear_accel_max_mps2=None))
    for _ in range(400):
        sim.accept_command(Twist(stamp=sim.stamp, v=robot_v, omega=0.0))
        if sim.step().collided:
            break
    return sim


def test_a_mover_walking_into_a_robot_at_rest_is_struck_not_a_collision():
    sim = _mover_towards_start(0.0)
    assert (sim.collisions, sim.struck) == (0, 1)  # one contact, counted once over the steps it lasts


def test_a_robot_backing_away_from_a_faster_mover_is_struck_too():
    sim = _mover_towards_start(-0.1)
    assert (sim.collisions, sim.struck) == (0, 1)


def test_a_robot_driving_into_a_mover_collides():
    sim = _mover_towards_start(0.2)
    assert (sim.collisions, sim.struck) == (1, 0)


def test_pedestrians_walk_to_their_goals_and_back_keeping_apart_whatever_the_sampling():
    """(W3): crowd_social10's pedestrians, a function of t alone (sampled backwards equals sampled
    forwards), reach their goals and turn back, and never overlap each other or leave the hall."""
    import numpy as np

    from apfnav.common.world import MoverPaths

    scenario = load_scenario("crowds/crowd_social10")
    forwards, backwards = MoverPaths.of(scenario), MoverPaths.of(scenario)
    times = np.arange(0.0, 60.0, 0.1)
    late = [backwards.positions(t) for t in times[::-1]][::-1]
    seen = np.array([forwards.positions(t) for t in times])  # (time, x/y, mover)
    assert np.array_equal(seen, np.array(late))
    goals = np.array([m.goal for m in scenario.movers])
    nearest = np.min(np.hypot(seen[:, 0] - goals[:, 0], seen[:, 1] - goals[:, 1]), axis=0)
    assert np.all(nearest < 0.35)  # each came within its turning radius of its goal
    assert np.all(np.hypot(seen[-1, 0] - goals[:, 0], seen[-1, 1] - goals[:, 1]) > 0.35)  # and walked on
    gaps = np.hypot(seen[:, 0, :, None] - seen[:, 0, None, :], seen[:, 1, :, None] - seen[:, 1, None, :])
    gaps[:, np.arange(10), np.arange(10)] = np.inf
    assert gaps.min() > 2 * 0.25
    ws = scenario.workspace
    assert seen[:, 0].min() > ws.x_min + 0.2 and seen[:, 0].max() < ws.x_max - 0.2


def test_wheel_odometry_drifts_as_the_scenario_says_while_the_truth_is_measured():
    """(D1): with 2 % scale error and no noise, 1 m driven straight reads 1.02 m; with noise the drift is
    seeded (the same seed, the same odometry); the summary's localization error is odometry to truth."""
    from apfnav.common.scenario import OdometryError

    def drive(error: OdometryError) -> WaffleSim:
        scenario = msgspec.structs.replace(load_scenario("paper_no_obstacle"), odometry=error)
        sim = WaffleSim(scenario, SimConfig(linear_accel_max_mps2=None))
        for _ in range(round(1.0 / 0.2 / 0.02)):  # 1 m at 0.2 m/s
            sim.accept_command(Twist(stamp=sim.stamp, v=0.2, omega=0.0))
            sim.step()
        return sim

    start = load_scenario("paper_no_obstacle").start
    scaled = drive(OdometryError(scale_error=0.02))
    along = (math.cos(start.theta), math.sin(start.theta))
    true_m = (scaled.state.x - start.x) * along[0] + (scaled.state.y - start.y) * along[1]
    odom = scaled.odometry()
    read_m = (odom.x - start.x) * along[0] + (odom.y - start.y) * along[1]
    assert read_m == pytest.approx(1.02 * true_m, rel=1e-9) and odom.v == pytest.approx(0.204)
    assert max(scaled.pose_errors.odometry) == pytest.approx(0.02 * true_m, rel=1e-6)
    noisy = OdometryError(noise_m_per_sqrt_m=0.01, heading_noise_rad_per_sqrt_m=0.01, seed=4)
    a, b = drive(noisy), drive(noisy)
    assert a.odometry() == b.odometry() and (a.state.x, a.state.y) == (b.state.x, b.state.y)
    assert a.odometry() != drive(msgspec.structs.replace(noisy, seed=5)).odometry()
    assert 0.0 < a.pose_errors.odometry[-1] < 0.05  # a few cm after a metre at 1 cm/√m
