"""Routes (P1)–(P6): grid, clearance, A*, sub-goals and unreachable goals, without Zenoh."""

import math

import numpy as np
import pytest

from apfnav.common.messages import LaserScan, ObstacleMap, Odometry, Workspace
from apfnav.services.apf.route import (
    EXACT_WITHIN_M,
    Grid,
    RouteConfig,
    RouteGuide,
    ScanGrid,
    clearance_m,
    line_clearance_m,
    plan_route,
    point_along,
    smooth_polyline,
)

WORKSPACE = Workspace(x_min=0.0, x_max=5.0, y_min=0.0, y_max=4.0)
R_B = 0.22


def wall_map(gap_m: float) -> ObstacleMap:
    """A wall across the workspace at x = 2.5 with one gap of ``gap_m`` centred on y = 2."""
    lo, hi = 2.0 - gap_m / 2, 2.0 + gap_m / 2
    return ObstacleMap(
        workspace=WORKSPACE, wall_x1=[2.5, 2.5], wall_y1=[0.0, hi], wall_x2=[2.5, 2.5], wall_y2=[lo, 4.0]
    )


def test_a_circle_occupies_exactly_the_cells_whose_centres_it_covers():
    grid = Grid.over(WORKSPACE, 0.05)
    grid.mark_circles(np.array([2.0]), np.array([2.0]), np.array([0.3]))
    rows, cols = np.nonzero(grid.occupied[1:-1, 1:-1])
    x, y = grid.centres(rows + 1, cols + 1)
    assert np.all(np.hypot(x - 2.0, y - 2.0) <= 0.3)
    assert len(rows) == pytest.approx(math.pi * 0.3**2 / 0.05**2, rel=0.1)


def test_the_clearance_is_the_distance_to_the_obstacle_within_a_cell():
    grid = Grid.from_map(ObstacleMap(workspace=WORKSPACE, xs=[2.0], ys=[2.0], radii=[0.3]), 0.05)
    clearance = clearance_m(grid)
    for x, y in [(2.0, 2.8), (3.0, 2.0), (1.5, 1.5)]:
        exact = min(math.hypot(x - 2.0, y - 2.0) - 0.3, x, y, 5.0 - x, 4.0 - y)
        assert clearance[grid.cell(x, y)] == pytest.approx(exact, abs=0.05 * math.sqrt(2))  # a cell diagonal


def test_the_clearance_is_measured_to_the_obstacles_surface_not_to_its_cells():
    """(P2) at every free cell's centre: the exact distance to the circle or the wall; to the window's border
    cells, whose centres lie half a cell inside its edge."""
    obstacle_map = ObstacleMap(
        workspace=WORKSPACE, xs=[2.0], ys=[2.0], radii=[0.3], wall_x1=[3.5], wall_y1=[0.5], wall_x2=[3.5], wall_y2=[3.5]
    )
    grid = Grid.from_map(obstacle_map, 0.05)
    clearance = clearance_m(grid)
    rows, cols = np.nonzero(~grid.occupied)
    x, y = grid.centres(rows, cols)
    to_wall = np.hypot(x - 3.5, y - np.clip(y, 0.5, 3.5))
    shapes = np.minimum(np.hypot(x - 2.0, y - 2.0) - 0.3, to_wall)
    border = np.minimum.reduce([x, y, 5.0 - x, 4.0 - y]) - 0.025
    exact = np.minimum(shapes, border)
    error = np.abs(clearance[rows, cols] - exact)
    # Within reach (beyond it, the distance transform's own) and where a shape is nearer than the border.
    measured = (exact <= EXACT_WITHIN_M - 0.05) & (shapes < border - 0.05)
    assert measured.sum() > 0.3 * measured.size and error[measured].max() < 1e-9
    assert error.max() < 0.05 * math.sqrt(2) / 2  # elsewhere within half a cell's diagonal


def test_a_route_goes_through_a_gap_wider_than_the_body_and_keeps_to_its_middle():
    grid = Grid.from_map(wall_map(0.8), 0.05)
    clearance = clearance_m(grid)
    route = plan_route(clearance, grid, (1.0, 2.0), (4.0, 2.0), R_B, RouteConfig())
    assert route is not None
    at_wall = np.argmin(np.abs(route.xs - 2.5))
    assert abs(route.ys[at_wall] - 2.0) < 0.05  # down the middle of the gap
    assert route.bottleneck_m == pytest.approx(0.4 - R_B, abs=0.05)  # what the gap allows beyond the body
    assert (route.xs[0], route.ys[0], route.xs[-1], route.ys[-1]) == (1.0, 2.0, 4.0, 2.0)


def test_a_route_of_neighbouring_cells_has_no_bottleneck_and_its_plan_is_a_valid_message():
    from apfnav.common.codec import ROUTE, encode
    from apfnav.common.messages import RoutePlan

    grid = Grid.from_map(wall_map(0.8), 0.05)
    route = plan_route(clearance_m(grid), grid, (1.0, 2.0), (1.04, 2.0), R_B, RouteConfig())
    assert route is not None and route.bottleneck_m is None  # no cell between start and goal
    plan = RoutePlan(
        stamp=0.0, version=1, mode="route", xs=route.xs.tolist(), ys=route.ys.tolist(), bottleneck_m=route.bottleneck_m
    )
    assert ROUTE.decode(encode(plan)).bottleneck_m is None


def test_no_route_through_a_gap_narrower_than_the_body():
    grid = Grid.from_map(wall_map(0.3), 0.05)
    assert plan_route(clearance_m(grid), grid, (1.0, 2.0), (4.0, 2.0), R_B, RouteConfig()) is None


def test_no_route_through_a_gap_the_body_fits_but_the_monitor_would_stop_in():
    from apfnav.services.lyapunov.core import DEFAULT_STOP_DISTANCE_M

    config = RouteConfig()
    assert config.passage_m >= DEFAULT_STOP_DISTANCE_M  # the route leaves the stop zone its room
    tight, wide = 2 * R_B + 0.06, 2 * (R_B + config.passage_m + 0.05)  # a cell either side for the wall's sampling
    for gap, passable in ((tight, False), (wide, True)):
        grid = Grid.from_map(wall_map(gap), 0.05)
        route = plan_route(clearance_m(grid), grid, (1.0, 2.0), (4.0, 2.0), R_B, config)
        assert (route is not None) == passable, gap


def test_a_goal_beside_a_wall_needs_only_room_for_the_body():
    grid = Grid.from_map(wall_map(2.0), 0.05)  # the wall's lower end is at y = 1
    goal = (3.0, 1.0 - R_B - 0.04)  # 4 cm from the wall: inside the passage room, not the body
    route = plan_route(clearance_m(grid), grid, (4.0, 0.5), goal, R_B, RouteConfig())
    assert route is not None and (route.xs[-1], route.ys[-1]) == goal


def test_the_route_keeps_its_margin_round_an_obstacle_in_open_space():
    grid = Grid.from_map(
        ObstacleMap(workspace=Workspace(x_min=0, x_max=8, y_min=0, y_max=6), xs=[4.0], ys=[3.0], radii=[0.5]), 0.05
    )
    config = RouteConfig()
    route = plan_route(clearance_m(grid), grid, (1.0, 3.0), (7.0, 3.0), R_B, config)
    body_clearance = np.hypot(route.xs - 4.0, route.ys - 3.0) - 0.5 - R_B
    assert body_clearance.min() >= config.margin_m - 0.06  # the smoothing may cut a little of it


def test_smoothing_holds_the_ends_and_rounds_a_staircase():
    xs, ys = np.arange(10.0), np.array([0, 1, 1, 2, 2, 3, 3, 4, 4, 5], float)
    sx, sy = smooth_polyline(xs, ys, 2)
    assert (sx[0], sy[0], sx[-1], sy[-1]) == (0.0, 0.0, 9.0, 5.0)
    assert np.abs(np.diff(sy, 2)).max() < np.abs(np.diff(ys, 2)).max()


def test_line_clearance_sees_a_wall_across_the_segment():
    grid = Grid.from_map(wall_map(0.3), 0.05)
    clearance = clearance_m(grid)
    assert line_clearance_m(clearance, grid, (1.0, 3.0), (4.0, 3.0)) < 0.05
    assert line_clearance_m(clearance, grid, (0.5, 1.0), (2.0, 1.0)) > 0.4


def guide_with_map(obstacle_map: ObstacleMap, goal=(4.0, 2.0)) -> RouteGuide:
    guide = RouteGuide(RouteConfig(), R_B)
    guide.set_map(obstacle_map)
    guide.set_goal(*goal)
    return guide


def test_the_guide_pulls_straight_at_the_goal_when_the_line_is_clear():
    guide = guide_with_map(ObstacleMap(workspace=WORKSPACE))
    attractor = guide.attractor(1.0, 2.0, 0.0)
    assert (attractor.x, attractor.y, attractor.is_subgoal, guide.mode) == (4.0, 2.0, False, "direct")


def test_the_guide_engages_a_route_when_the_line_is_blocked_and_walks_its_subgoal_ahead():
    guide = guide_with_map(wall_map(0.8), goal=(4.0, 3.5))
    first = guide.attractor(1.0, 3.5, 0.0)
    assert guide.mode == "route" and first.is_subgoal and guide.route is not None
    assert math.hypot(first.x - 1.0, first.y - 3.5) == pytest.approx(RouteConfig().lookahead_m, abs=0.06)
    assert first.distance_to_go_m == pytest.approx(guide.route.length_m, abs=0.01)
    ahead = point_along(guide.route, 1.5)
    second = guide.attractor(*ahead, 1.0)
    assert second.distance_to_go_m < first.distance_to_go_m - 1.4  # progress is measured along the route


def test_a_goal_that_no_route_reaches_is_unreachable_with_the_reason():
    guide = guide_with_map(wall_map(0.3))
    guide.attractor(1.0, 2.0, 0.0)
    assert guide.mode == "unreachable" and "(the body's 0.44 m and" in guide.detail


def test_a_goal_inside_an_obstacle_is_unreachable():
    guide = RouteGuide(RouteConfig(), R_B)
    guide.set_map(ObstacleMap(workspace=WORKSPACE))
    guide.set_goal(4.0, 2.0, overlap_m=0.12)
    guide.attractor(1.0, 2.0, 0.0)
    assert guide.mode == "unreachable" and "inside an obstacle" in guide.detail and "0.12 m" in guide.detail


def scan_of_wall_at(distance_m: float, beams: int = 360, half_angle_rad: float = math.pi / 3) -> LaserScan:
    """Beams within ``half_angle_rad`` of ahead hit a wall ``distance_m`` ahead (perpendicular); others see nothing."""
    angles = np.arange(beams) * 2 * math.pi / beams
    ranges = [distance_m / math.cos(a) if math.cos(a) > math.cos(half_angle_rad) else math.inf for a in angles]
    return LaserScan(
        stamp=0.0,
        angle_min_rad=0.0,
        angle_max_rad=(beams - 1) * 2 * math.pi / beams,
        angle_increment_rad=2 * math.pi / beams,
        range_min_m=0.12,
        range_max_m=3.5,
        ranges_m=[min(r, math.inf) if r <= 3.5 else math.inf for r in ranges],
    )


def test_the_scan_grid_holds_what_stood_still_for_four_scans_and_clears_what_moved():
    grid = ScanGrid.over(WORKSPACE, 0.05)
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    wall_cell = grid.cell(2.5, 2.0)
    for seen in range(1, 5):
        grid.add_scan(scan_of_wall_at(1.5), pose)
        assert bool(grid.occupied[wall_cell]) == (seen >= 4)
    for _ in range(10):  # the "wall" moved 0.5 m further: beams now pass through its old cells
        grid.add_scan(scan_of_wall_at(2.0), pose)
    assert not grid.occupied[wall_cell] and grid.occupied[grid.cell(3.0, 2.0)]


def test_layered_a_return_on_the_map_s_surface_adds_nothing_and_one_off_it_does():
    """(O1) on the grid: the map's wall seen by the lidar leaves the grid the map's; a wall the map does
    not list becomes an obstacle."""
    grid = ScanGrid.over_map(
        ObstacleMap(workspace=WORKSPACE, wall_x1=[2.5], wall_y1=[0.5], wall_x2=[2.5], wall_y2=[3.5]), 0.05
    )
    mapped = grid.occupied.copy()
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    for _ in range(6):
        grid.add_scan(scan_of_wall_at(1.5, half_angle_rad=math.radians(30)), pose)
    assert np.array_equal(grid.occupied, mapped)
    for _ in range(6):
        grid.add_scan(scan_of_wall_at(1.0, half_angle_rad=math.radians(30)), pose)
    assert grid.occupied[grid.cell(2.0, 2.0)] and not mapped[grid.cell(2.0, 2.0)]


def test_from_the_scan_a_route_is_planned_again_when_something_standing_still_blocks_it():
    guide = RouteGuide(RouteConfig(), R_B)
    guide.set_window(WORKSPACE)
    guide.set_goal(4.0, 2.0)
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    for _ in range(4):  # a 1.1 m wall 1.5 m ahead, seen standing still: the straight line is blocked
        guide.add_scan(scan_of_wall_at(1.5, half_angle_rad=math.radians(20)), pose)
    guide.attractor(1.0, 2.0, 0.0)
    first = guide.route
    assert guide.mode == "route" and first is not None
    side_y = float(first.ys[np.argmin(np.abs(first.xs - 2.5))])
    assert abs(side_y - 2.0) > 0.55 + R_B  # round one end of the wall
    # Something new stands on the route: a wall across the side the route took, seen for four scans.
    blocker = ObstacleMap(
        workspace=WORKSPACE, wall_x1=[2.3], wall_y1=[side_y - 0.6], wall_x2=[2.3], wall_y2=[side_y + 0.6]
    )
    grid = Grid.from_map(blocker, 0.05)
    guide.grid.log_odds[grid.occupied & ~grid_border(grid)] = 4.0
    guide.grid.occupied = guide.grid.log_odds >= 3.0
    guide.grid.mark_border()
    guide._dirty = guide._occupancy_changed = True  # what add_scan sets: the grid and its occupancy changed
    version = guide.version
    guide.attractor(1.0, 2.0, 1.0)
    assert guide.version > version and guide.route is not first
    rows, cols, _ = guide.grid.cells(guide.route.xs[1:-1], guide.route.ys[1:-1])
    assert float(np.min(clearance_m(guide.grid)[rows, cols])) >= R_B  # the new route fits everywhere


def grid_border(grid: Grid) -> np.ndarray:
    border = np.zeros(grid.shape, dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    return border


def test_a_goal_outside_the_mapped_area_is_unreachable_and_says_where_the_area_is():
    guide = guide_with_map(ObstacleMap(workspace=WORKSPACE), goal=(7.0, 2.0))
    guide.attractor(1.0, 2.0, 0.0)
    assert guide.mode == "unreachable" and "outside the area the planner maps, x 0.00..5.00" in guide.detail


def two_gap_map() -> ObstacleMap:
    """A wall across the workspace at x = 2.5 with a 0.74 m gap at y = 2 (on the way) and a 1.2 m gap at y = 3.3."""
    return ObstacleMap(
        workspace=WORKSPACE,
        wall_x1=[2.5, 2.5, 2.5],
        wall_y1=[0.0, 2.37, 3.9],
        wall_x2=[2.5, 2.5, 2.5],
        wall_y2=[1.63, 2.7, 4.0],
    )


def crosses_wall_at(route) -> float:
    """The y at which a route crosses x = 2.5."""
    k = int(np.argmin(np.abs(route.xs - 2.5)))
    return float(route.ys[k])


def test_a_stall_on_a_route_plans_it_again_round_its_narrowest_stretch_and_without_another_way_it_stands():
    """(P8): the route takes the near, narrow gap; stalled in front of it, the guide closes it and goes
    by the wide one. With one gap only there is no other way: the bypass says no and the route stays."""
    guide = RouteGuide(RouteConfig(cost_weight=0.5), R_B)  # a light margin cost: the short way is the narrow one
    guide.set_map(two_gap_map())
    guide.set_goal(4.0, 2.0)
    guide.attractor(1.8, 2.0, 0.0)
    assert guide.mode == "route" and abs(crosses_wall_at(guide.route) - 2.0) < 0.05
    version = guide.version
    assert guide.bypass(1.9, 2.0)
    wide = (2.7 + R_B - 0.05, 3.9 - R_B + 0.05)  # the body's centre through the wide gap (a cell either way)
    assert guide.version == version + 1 and wide[0] <= crosses_wall_at(guide.route) <= wide[1]
    assert guide.attractor(1.9, 2.0, 1.0).is_subgoal  # the field now pulls towards the wide gap
    guide.set_goal(4.0, 2.0)  # a new goal forgets the closures: the narrow gap is the way again
    guide.attractor(1.8, 2.0, 2.0)
    assert abs(crosses_wall_at(guide.route) - 2.0) < 0.05

    only = guide_with_map(wall_map(0.74), goal=(4.0, 2.0))
    only.attractor(1.8, 2.0, 0.0)
    route, version = only.route, only.version
    assert only.mode == "route" and not only.bypass(1.9, 2.0)
    assert (only.route, only.version) == (route, version)


def test_a_robot_that_drifted_close_to_something_still_has_a_route_out():
    """The start's free neighbourhood is passable: the robot 0.15 m from a wall (where the body would not fit
    a route) gets a route to a goal, not 'unreachable'."""
    obstacle_map = ObstacleMap(workspace=WORKSPACE, wall_x1=[2.5], wall_y1=[0.0], wall_x2=[2.5], wall_y2=[3.0])
    grid = Grid.from_map(obstacle_map, 0.05)
    clearance = clearance_m(grid)
    start = (2.35, 1.0)
    assert clearance[grid.cell(*start)] < R_B
    route = plan_route(clearance, grid, start, (4.0, 1.0), R_B, RouteConfig())
    assert route is not None and route.ys.max() > 3.0  # round the wall's end


def test_a_surface_first_seen_stands_still_but_one_in_space_seen_empty_is_a_mover():
    """What the scan grid has not seen standing still is a mover only where beams had seen empty space: a wall
    coming into view is not inflated for its first scans; a thing walking into seen-empty space is."""
    guide = RouteGuide(RouteConfig(), R_B)
    guide.set_window(WORKSPACE)
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    guide.add_scan(scan_of_wall_at(2.0), pose)  # first sight of a wall 2 m ahead (x = 3.0): nothing known there
    assert not guide.moving_at(np.array([3.0]), np.array([2.0]))[0]
    guide.add_scan(scan_of_wall_at(1.5), pose)  # now something 0.5 m nearer, where the beams had passed
    assert guide.moving_at(np.array([2.5]), np.array([2.0]))[0]
    assert not guide.static_at(np.array([2.5]), np.array([2.0]))[0]


def test_a_scan_that_changes_no_cell_s_occupancy_keeps_the_clearance_as_it_was():
    guide = RouteGuide(RouteConfig(), R_B)
    guide.set_window(WORKSPACE)
    guide.set_goal(4.0, 2.0)
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    scan = scan_of_wall_at(1.5, half_angle_rad=math.radians(20))
    changed = [guide.grid.add_scan(scan, pose) for _ in range(12)]
    # The wall's cells become occupied from the fourth scan on (a cell both hit and passed, later); then the
    # same scan changes nothing.
    assert changed[:4] == [False, False, False, True] and not any(changed[8:])
    guide.attractor(1.0, 2.0, 0.0)
    measured = guide._clearance
    guide.add_scan(scan, pose)
    guide.attractor(1.0, 2.0, 0.2)
    assert guide._clearance is measured
    np.testing.assert_array_equal(measured, clearance_m(guide.grid))


def test_grids_over_equal_maps_share_the_static_layer_and_never_write_it():
    """A fleet planner's robots get the same map: one static layer, read-only; each robot's scans and
    keep-out zones stay its own."""
    world = ObstacleMap(
        workspace=WORKSPACE, xs=[3.0], ys=[1.0], radii=[0.3], wall_x1=[2.5], wall_y1=[2.0], wall_x2=[2.5], wall_y2=[3.5]
    )
    first, second = ScanGrid.over_map(world, 0.05), ScanGrid.over_map(ObstacleMap(**msgspec_fields(world)), 0.05)
    assert first.static is second.static and first.surface is second.surface is first.static_surface
    assert not first.static.flags.writeable and not first.surface.flags.writeable
    before = first.surface.copy()
    pose = Odometry(stamp=0.0, x=1.0, y=2.0, theta=0.0)
    for _ in range(6):  # a wall the map does not list, seen by the first robot only
        first.add_scan(scan_of_wall_at(1.0, half_angle_rad=math.radians(30)), pose)
    assert first.occupied[first.cell(2.0, 2.0)] and not second.occupied[second.cell(2.0, 2.0)]
    guide = RouteGuide(RouteConfig(), R_B)
    guide.keepout = (np.array([0.5]), np.array([0.5]), np.array([0.5]), np.array([3.5]))
    guide.set_map(world, learn_from_scans=True)  # its keep-out edge is written into a copy of its own
    assert guide.grid.occupied[guide.grid.cell(0.5, 2.0)] and not second.occupied[second.cell(0.5, 2.0)]
    np.testing.assert_array_equal(second.surface, before)
    # The second robot's grid is still the map's, whatever the first saw and the third kept out.
    np.testing.assert_array_equal(clearance_m(second), clearance_m(Grid.from_map(world, 0.05)))


def msgspec_fields(struct) -> dict:
    return {name: getattr(struct, name) for name in struct.__struct_fields__}
