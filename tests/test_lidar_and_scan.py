"""The simulated lidar against a per-beam brute force, the scan message's validation, and the scan field."""

import math

import msgspec
import numpy as np
import pytest

from apfnav.common.codec import Codec, InvalidMessageError, encode
from apfnav.common.messages import LaserScan, Odometry, Workspace
from apfnav.common.obstacles import Obstacles
from apfnav.common.scan import ScanPlacer, place_scan, world_changed
from apfnav.common.scenario import Circle, GoalSpec, Mover, Pose2D, Scenario, Wall, load_scenario
from apfnav.services.apf.core import ApfConfig, ApfPlanner
from apfnav.services.sim.core import WaffleSim
from apfnav.services.sim.lidar import LidarModel

SCAN = Codec(LaserScan, max_payload_bytes=1 << 20)


def random_world(seed, circles=40, walls=30, side=8.0):
    rng = np.random.default_rng(seed)
    return Scenario(
        name="w",
        workspace=Workspace(0.0, side, 0.0, side),
        start=Pose2D(x=0.5, y=0.5),
        goal=GoalSpec(x=side - 0.5, y=side - 0.5),
        obstacles=[
            Circle(x=float(x), y=float(y), radius=float(r))
            for x, y, r in zip(rng.uniform(1, side - 1, circles), rng.uniform(1, side - 1, circles),
                               rng.uniform(0.05, 0.4, circles), strict=True)
        ],
        walls=[
            Wall(x1=float(x), y1=float(y), x2=float(x + 1.2 * math.cos(a)), y2=float(y + 1.2 * math.sin(a)))
            for x, y, a in zip(rng.uniform(1, side - 2, walls), rng.uniform(1, side - 2, walls),
                               rng.uniform(0, math.pi, walls), strict=True)
        ],
    )


def brute_force_ranges(model, x, y, theta):
    """Each beam against each circle and segment in plain Python: an independent check of the vectorised cast."""
    ox, oy = model.sensor_origin(x, y, theta)
    out = []
    for k in range(model.config.beams):
        ux, uy = math.cos(theta + k * model.increment), math.sin(theta + k * model.increment)
        best = math.inf
        for cx, cy, r in model.circles.T:
            fx, fy = ox - cx, oy - cy
            b, c = fx * ux + fy * uy, fx * fx + fy * fy - r * r
            if b * b - c >= 0:
                t = 0.0 if c <= 0 else -b - math.sqrt(b * b - c)
                if t >= 0:
                    best = min(best, t)
        for x1, y1, x2, y2 in model.segments.T:
            ex, ey, wx, wy = x2 - x1, y2 - y1, x1 - ox, y1 - oy
            den = ux * ey - uy * ex
            if abs(den) > 1e-12:
                t, s = (wx * ey - wy * ex) / den, (wx * uy - wy * ux) / den
                if 0 <= s <= 1 and t >= 0:
                    best = min(best, t)
        out.append(best if best <= model.config.range_max_m else math.inf)
    return np.array(out)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_vectorised_ray_cast_equals_a_per_beam_brute_force(seed):
    model = LidarModel(random_world(seed))
    rng = np.random.default_rng(seed + 10)
    for x, y, theta in zip(rng.uniform(0.5, 7.5, 3), rng.uniform(0.5, 7.5, 3), rng.uniform(-4, 4, 3), strict=True):
        fast, slow = model.true_ranges(x, y, theta), brute_force_ranges(model, x, y, theta)
        assert np.array_equal(np.isinf(fast), np.isinf(slow))
        finite = np.isfinite(slow)
        assert np.max(np.abs(fast[finite] - slow[finite]), initial=0.0) < 1e-9


def test_a_scan_sees_movers_from_the_sensor_offset_with_rep_117_infinities():
    scenario = load_scenario("crossing_mover")
    sim = WaffleSim(scenario)
    scan = sim.scan()
    assert scan.stamp == 0.0 and len(scan.ranges_m) == 360 and scan.offset_x_m == -0.064
    ranges = np.array(scan.ranges_m)
    assert not np.isnan(ranges).any() and np.isinf(ranges).any()  # most of the 6 m room is beyond 3.5 m
    # Behind the robot (beam 180) the bound x = 0 is 0.5 − 0.064 m from the sensor (1 cm noise).
    assert ranges[180] == pytest.approx(0.436, abs=0.05)
    # The mover at (3.0, 0.3) is out of range at the start; at 9 s it stands on the route, 2 m ahead.
    model = LidarModel(scenario, msgspec.structs.replace(scenario.lidar, noise_std_m=0.0))
    ahead = model.true_ranges(1.0, 2.5, 0.0, (np.array([3.0]), np.array([2.5]), np.array([0.25])))
    assert ahead[0] == pytest.approx(3.0 - 0.25 - (1.0 - 0.064))
    nearest = model.true_ranges(1.0, 2.5, 0.0, (np.array([1.3]), np.array([2.5]), np.array([0.25])))
    assert nearest[0] == pytest.approx(1.3 - 0.25 - 0.936)  # 0.114 m: nearer than range_min once measured


def test_scans_are_taken_at_the_lidar_rate_and_repeat_with_the_seed():
    scenario = load_scenario("paper_obstacle")
    first, second = WaffleSim(scenario), WaffleSim(scenario)
    stamps = []
    for sim in (first, second):
        scans = []
        for _ in range(30):
            scan = sim.scan()
            if scan is not None:
                scans.append(scan)
            sim.step()
        stamps.append([s.stamp for s in scans])
        sim.scans = scans
    assert stamps[0] == stamps[1] == pytest.approx([0.0, 0.2, 0.4])  # 5 Hz at 50 Hz
    assert [s.ranges_m for s in first.scans] == [s.ranges_m for s in second.scans]  # seeded noise


def good_scan(**changes):
    fields = dict(
        stamp=1.0,
        angle_min_rad=0.0,
        angle_max_rad=2 * math.pi * 359 / 360,
        angle_increment_rad=2 * math.pi / 360,
        range_min_m=0.12,
        range_max_m=3.5,
        ranges_m=[1.0] * 358 + [math.inf, -math.inf],
    )
    return msgspec.msgpack.encode({"type": "LaserScan", **(fields | changes)})


def test_a_good_scan_decodes_with_its_infinities():
    scan = SCAN.decode(good_scan())
    assert scan.ranges_m[-2:] == [math.inf, -math.inf]


@pytest.mark.parametrize(
    "changes",
    [
        {"ranges_m": [1.0] * 359},  # one beam short for its angles
        {"angle_max_rad": math.pi},  # angles for 181 beams, 360 given
        {"ranges_m": [1.0] * 359 + [math.nan]},
        {"ranges_m": [1.0] * 359 + [-0.5]},  # negative and finite
        {"angle_increment_rad": 0.0},
        {"range_min_m": 4.0},
        {"stamp": -1.0},
    ],
)
def test_bad_scans_are_refused_by_the_decoder(changes):
    with pytest.raises(InvalidMessageError):
        SCAN.decode(good_scan(**changes))


def test_a_backward_scan_stamp_is_refused_but_a_restart_at_zero_is_taken():
    placer = ScanPlacer(reach_m=1.0)
    placer.on_scan(SCAN.decode(good_scan(stamp=1.0)))
    with pytest.raises(InvalidMessageError, match="older"):
        placer.on_scan(SCAN.decode(good_scan(stamp=0.5)))
    placer.on_scan(SCAN.decode(good_scan(stamp=0.0)))


def test_a_scan_is_used_from_the_step_after_it_whichever_arrives_first():
    scan = SCAN.decode(good_scan(stamp=0.2, ranges_m=[0.5] * 360))
    for scan_first in (True, False):
        placer = ScanPlacer(reach_m=1.0)
        if scan_first:
            placer.on_scan(scan)
        assert placer.on_odom(Odometry(stamp=0.2, x=1.0, y=1.0, theta=0.0)) is None
        if not scan_first:
            placer.on_scan(scan)
        placed = placer.on_odom(Odometry(stamp=0.22, x=1.02, y=1.0, theta=0.0))
        assert placed is not None and placed.stamp == 0.2 and len(placed.xs) == 360
        # A ring of returns 0.5 m round the sensor, placed with the pose at 0.2 (not 0.22).
        assert np.hypot(placed.xs - 1.0, placed.ys - 1.0).max() == pytest.approx(0.5)


def test_a_scan_re_sent_after_the_next_odometry_placed_it_is_not_placed_again():
    scan = SCAN.decode(good_scan(stamp=0.2, ranges_m=[0.5] * 360))
    placer = ScanPlacer(reach_m=1.0)
    placer.on_scan(scan)
    placer.on_odom(Odometry(stamp=0.2, x=1.0, y=1.0, theta=0.0))
    assert placer.on_odom(Odometry(stamp=0.22, x=1.02, y=1.0, theta=0.0)) is not None
    placer.on_scan(scan)  # the lockstep re-send of step 0.2, handled after odometry 0.22 (another callback)
    placer.on_scan(scan)
    assert placer.on_odom(Odometry(stamp=0.24, x=1.04, y=1.0, theta=0.0)) is None  # placed once, not twice
    later = SCAN.decode(good_scan(stamp=0.4, ranges_m=[0.5] * 360))
    placer.on_scan(later)
    placer.on_odom(Odometry(stamp=0.4, x=1.1, y=1.0, theta=0.0))
    placed = placer.on_odom(Odometry(stamp=0.42, x=1.12, y=1.0, theta=0.0))
    assert placed is not None and placed.stamp == 0.4


def map_and_scan_forces(scenario, poses):
    model = LidarModel(scenario, msgspec.structs.replace(scenario.lidar, noise_std_m=0.0))
    config = ApfConfig(robot_radius_m=scenario.robot_radius)
    by_map = ApfPlanner(config)
    by_map.set_obstacle_map(scenario.obstacle_map())
    by_map.set_goal(scenario.goal_message())
    out = []
    for x, y, theta in poses:
        placed = place_scan(model.scan(0.0, x, y, theta), Odometry(stamp=0.0, x=x, y=y, theta=theta), 0.9)
        by_scan = ApfPlanner(config)
        circles = (placed.rep_xs, placed.rep_ys, np.zeros(len(placed.rep_xs)))
        by_scan.set_obstacles(Obstacles.of_circles(*circles, config.robot_radius_m))
        by_scan.set_goal(scenario.goal_message())
        out.append((by_map.forces(x, y).repulsive, by_scan.forces(x, y).repulsive, len(placed.xs), len(placed.rep_xs)))
    return out


def test_a_pillar_seen_by_dozens_of_beams_pushes_like_the_pillar_from_the_map():
    scenario = load_scenario("paper_obstacle")
    poses = [(1.8, 2.2, 0.7), (2.5, 2.0, 1.0), (3.0, 3.3, -2.0), (2.2, 3.4, 0.0)]
    for f_map, f_scan, beams_on_it, terms in map_and_scan_forces(scenario, poses):
        assert beams_on_it >= 30 and terms == 1
        assert math.hypot(f_scan[0] - f_map[0], f_scan[1] - f_map[1]) <= 0.03 * math.hypot(*f_map)


def test_a_wall_from_the_scan_pushes_like_the_wall_from_the_map():
    scenario = load_scenario("corridor_walls")
    poses = [(3.0, 1.25, 0.0), (5.5, 1.9, 0.3), (2.0, 1.1, -0.5)]
    for f_map, f_scan, _, _ in map_and_scan_forces(scenario, poses):
        assert math.hypot(f_scan[0] - f_map[0], f_scan[1] - f_map[1]) <= 0.05 * math.hypot(*f_map) + 1e-9


def test_the_world_changed_only_when_returns_moved_or_appeared():
    rng = np.random.default_rng(0)
    xs, ys = np.linspace(0, 1, 60), np.full(60, 0.5)
    noisy = (xs + rng.normal(0, 0.01, 60), ys + rng.normal(0, 0.01, 60))
    assert not world_changed(*noisy, xs, ys)  # the same wall, 1 cm noise
    assert world_changed(xs[:20], ys[:20] + 0.08, xs, ys)  # 20 returns moved 8 cm
    assert not world_changed(xs[:3], ys[:3] + 0.08, xs, ys)  # 3 are not enough


def test_the_scan_message_round_trips():
    scan = LidarModel(load_scenario("paper_obstacle")).scan(0.4, 1.0, 1.0, 0.3)
    assert SCAN.decode(encode(scan)) == scan


def test_a_mover_moves_at_its_speed_and_bounces_off_the_bounds():
    from apfnav.common.world import MoverPaths

    scenario = load_scenario("crossing_mover")
    paths = MoverPaths.of(scenario)
    assert paths.positions(5.0)[1][0] == pytest.approx(0.3 + 0.2 * 5.0)
    top = scenario.workspace.y_max - 0.25
    assert paths.positions(30.0)[1][0] == pytest.approx(top - (0.3 + 0.2 * 30.0 - top))  # reflected
    along = msgspec.structs.replace(
        scenario, movers=[Mover(x=1.0, y=1.0, radius=0.2, waypoints=[[3.0, 1.0], [3.0, 2.0]], speed=0.5)]
    )
    way = MoverPaths.of(along)
    assert [float(v[0]) for v in way.positions(2.0)] == pytest.approx([2.0, 1.0])
    assert [float(v[0]) for v in way.positions(5.0)] == pytest.approx([3.0, 1.5])  # 2.5 m along the path
    assert [float(v[0]) for v in way.positions(7.0)] == pytest.approx([3.0, 1.5])  # back again


def smooth_scan_planner(scenario: Scenario) -> ApfPlanner:
    """The smooth profile's field without routes: every piece counts as standing still."""
    from apfnav.services.apf.core import smooth_apf_config

    config = msgspec.structs.replace(smooth_apf_config(), routes=False, robot_radius_m=scenario.robot_radius)
    planner = ApfPlanner(config)
    planner.set_goal(scenario.goal_message())
    return planner


def noiseless_scan(scenario: Scenario, x: float, y: float, theta: float, stamp: float = 0.0):
    from apfnav.services.apf.core import scan_reach_m, smooth_apf_config

    model = LidarModel(scenario, msgspec.structs.replace(scenario.lidar, noise_std_m=0.0))
    pose = Odometry(stamp=stamp, x=x, y=y, theta=theta)
    return place_scan(model.scan(stamp, x, y, theta), pose, scan_reach_m(smooth_apf_config()))


def test_every_kept_return_is_in_one_piece_and_each_piece_s_nearest_is_its_representative():
    """(S3)/(S4)/(S4p) on a scan of the corridor: the pieces cover the kept returns once, in beam order."""
    prepared = noiseless_scan(load_scenario("corridor_walls"), 3.0, 1.25, 0.0).prepared
    points, starts, nearest = prepared.piece_points, prepared.piece_starts, prepared.representatives
    assert len(starts) == len(nearest) >= 2
    assert sorted(points.tolist()) == list(range(len(prepared.xs)))
    distance = np.hypot(prepared.xs, prepared.ys)
    for j, (lo, hi) in enumerate(zip(starts, [*starts[1:], len(points)], strict=True)):
        piece = points[lo:hi]
        assert nearest[j] in piece and distance[nearest[j]] == distance[piece].min()
        beams = (piece - piece[0]) % len(prepared.xs)
        assert np.all(np.diff(beams) == 1)  # consecutive returns


def test_between_scans_a_wall_s_push_follows_the_robot_as_the_map_s_does():
    """(S4p): 5 cm on from where the scan was taken, a wall's term is still square to the wall (the map's);
    one point at the scan-time nearest return would have swung its push by atan(5 cm / d)."""
    scenario = load_scenario("corridor_walls")
    by_map = smooth_scan_planner(scenario)
    by_map.set_obstacle_map(scenario.obstacle_map())
    x, y = 3.0, 1.25
    placed = noiseless_scan(scenario, x, y, 0.0)
    pieces, points = smooth_scan_planner(scenario), smooth_scan_planner(scenario)
    for planner, on in ((pieces, True), (points, False)):
        planner.config = msgspec.structs.replace(planner.config, scan_pieces=on)
        planner.set_obstacles(Obstacles.none(scenario.robot_radius).with_layer(planner.scan_circles(placed)))
    f_map = by_map.forces(x + 0.05, y).repulsive
    f_pieces, f_points = pieces.forces(x + 0.05, y).repulsive, points.forces(x + 0.05, y).repulsive
    assert math.hypot(f_pieces[0] - f_map[0], f_pieces[1] - f_map[1]) <= 0.05 * math.hypot(*f_map)
    assert math.hypot(f_points[0] - f_map[0], f_points[1] - f_map[1]) > 2 * math.hypot(
        f_pieces[0] - f_map[0], f_pieces[1] - f_map[1]
    )


def test_a_new_scan_s_layer_takes_over_linearly_over_one_scan_period():
    """(S6): at the k-th step after a new layer the push is (1 − w) old + w new with w = k τ / 0.2 s, then the
    new layer's alone; the step a layer comes, the field has moved a tenth of the way."""
    from apfnav.common.messages import Goal

    scenario = load_scenario("paper_obstacle")
    planner = smooth_scan_planner(scenario)
    first = noiseless_scan(scenario, 2.0, 2.0, 0.0)
    second = noiseless_scan(msgspec.structs.replace(scenario, obstacles=[]), 2.0, 2.0, 0.0)  # the pillar gone
    planner.set_goal(Goal(x=scenario.goal.x, y=scenario.goal.y))
    planner.set_obstacles(Obstacles.none(scenario.robot_radius).with_layer(planner.scan_circles(first)))
    odom = Odometry(stamp=0.0, x=2.0, y=2.0, theta=0.0)
    old = planner.step(odom)
    planner.set_obstacles(Obstacles.none(scenario.robot_radius).with_layer(planner.scan_circles(second)))
    assert math.hypot(old.f_rep_x, old.f_rep_y) > 1.0
    for k in range(1, 13):
        now = planner.step(Odometry(stamp=0.02 * k, x=2.0, y=2.0, theta=0.0))
        w = min(1.0, k * 0.02 / 0.2)
        assert (now.f_rep_x, now.f_rep_y) == pytest.approx(((1 - w) * old.f_rep_x, (1 - w) * old.f_rep_y), abs=1e-9)
