"""The obstacle model's buckets (NearIndex): near ones found, none missed, and the cores' answers unchanged."""

import numpy as np
import pytest

from apfnav.common import obstacles as obstacle_model
from apfnav.common.messages import ObstacleMap, Workspace
from apfnav.common.obstacles import INDEX_FROM, Layer, LayeredIndex, NearIndex, Obstacles, explained
from apfnav.services.apf.core import FieldTerms
from apfnav.services.lyapunov.core import CollisionMonitor

R_B = 0.22


def big_map(seed: int, circles: int = 300, walls: int = 60, side: float = 30.0) -> ObstacleMap:
    rng = np.random.default_rng(seed)
    x1, y1 = rng.uniform(0, side, walls), rng.uniform(0, side, walls)
    angle, length = rng.uniform(0, np.pi, walls), rng.uniform(0.2, 4.0, walls)
    return ObstacleMap(
        workspace=Workspace(0.0, side, 0.0, side),
        xs=rng.uniform(0, side, circles).tolist(),
        ys=rng.uniform(0, side, circles).tolist(),
        radii=rng.uniform(0.05, 0.6, circles).tolist(),
        wall_x1=x1.tolist(),
        wall_y1=y1.tolist(),
        wall_x2=(x1 + length * np.cos(angle)).tolist(),
        wall_y2=(y1 + length * np.sin(angle)).tolist(),
    )


def points(seed: int, n: int = 400, side: float = 30.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2.0, side + 2.0, (n, 2))


@pytest.mark.parametrize("reach", [0.05, 0.6, 1.5])
def test_the_buckets_hold_every_circle_and_wall_nearer_than_the_reach_in_ascending_order(reach):
    obstacles = Obstacles.of_map(big_map(1), R_B)
    index = NearIndex(obstacles, reach)
    for x, y in points(2):
        circles, walls = index.near(x, y)
        assert np.all(np.diff(circles) > 0) and np.all(np.diff(walls) > 0)
        near_circles = np.flatnonzero(obstacles.circle_clearances(x, y)[0] < reach)
        near_walls = np.flatnonzero(obstacles.wall_clearances(x, y)[0] < reach)
        assert set(near_circles) <= set(circles) and set(near_walls) <= set(walls)
    # Near, not all: a bucket lists what reaches into it.
    counts = [len(index.near(x, y)[0]) for x, y in points(3)]
    assert max(counts) < len(obstacles.cx) / 5


def test_nearest_clearances_are_those_of_all_circles_and_walls():
    obstacles = Obstacles.of_map(big_map(4), R_B)
    assert obstacles._index_for(1.0) is not None
    for x, y in points(5):
        assert obstacles.circle_clearance(x, y) == np.min(obstacles.circle_clearances(x, y)[0])
        assert obstacles.wall_clearance(x, y) == np.min(obstacles.wall_clearances(x, y)[0])


def _without_buckets(monkeypatch, obstacles: Obstacles) -> None:
    monkeypatch.setattr(obstacle_model, "INDEX_FROM", 10**9)
    obstacles._indices.clear()
    if obstacles._static is not None:
        obstacles._static._indices.clear()


def _with_layer(obstacles: Obstacles) -> Obstacles:
    rng = np.random.default_rng(9)
    xs, ys = rng.uniform(0, 30, 12), rng.uniform(0, 30, 12)
    segments = tuple(rng.uniform(0, 30, 5) for _ in range(4))
    return obstacles.with_layer(
        Layer(xs, ys, rng.uniform(0.0, 0.1, 12), rng.uniform(size=12) < 0.5, segments, np.array([0, 0, 1, 1, 2]))
    )


@pytest.mark.parametrize("layered", [False, True])
def test_the_field_s_terms_from_the_buckets_are_those_of_all_bit_for_bit(monkeypatch, layered):
    obstacles = Obstacles.of_map(big_map(6), R_B)
    if layered:
        obstacles = _with_layer(obstacles)
        assert isinstance(obstacles._index_for(1.0), LayeredIndex)  # a scan's layer builds no buckets
    bucketed = FieldTerms(obstacles, 1.0, 0.01)
    assert obstacles.count > INDEX_FROM and obstacles._index_for(1.0) is not None
    answers = [bucketed.in_reach(x, y) for x, y in points(7)]
    _without_buckets(monkeypatch, obstacles)
    plain = FieldTerms(obstacles, 1.0, 0.01)
    assert obstacles._index_for(1.0) is None
    for (x, y), got in zip(points(7), answers, strict=True):
        want = plain.in_reach(x, y)
        for a, b in zip(got[:3], want[:3], strict=True):
            np.testing.assert_array_equal(a, b)
        assert (got[3] is None) == (want[3] is None)
        if want[3] is not None:
            np.testing.assert_array_equal(got[3], want[3])


def test_the_monitor_decides_the_same_from_the_buckets(monkeypatch):
    obstacles = _with_layer(Obstacles.of_map(big_map(8), R_B))
    monitor = CollisionMonitor(robot_radius_m=R_B)
    monitor.set_obstacles(obstacles)
    rng = np.random.default_rng(10)
    poses = [(x, y, rng.uniform(-np.pi, np.pi), rng.choice([-0.2, 0.2])) for x, y in points(11, n=600)]
    bucketed = [monitor.blocks(*pose) for pose in poses]
    _without_buckets(monkeypatch, obstacles)
    assert bucketed == [monitor.blocks(*pose) for pose in poses]
    assert 0 < sum(bucketed) < len(poses)  # both answers occur


def test_a_return_is_explained_by_the_map_as_by_all_its_surfaces(monkeypatch):
    static = Obstacles.of_map(big_map(12), R_B)
    rng = np.random.default_rng(13)
    centre = rng.uniform(5, 25, 2)
    xs, ys = centre[0] + rng.uniform(-3.5, 3.5, 500), centre[1] + rng.uniform(-3.5, 3.5, 500)
    got = explained(static, xs, ys, 0.3)
    radii = static.grown - R_B
    dist = np.hypot(xs[:, None] - static.cx[None, :], ys[:, None] - static.cy[None, :])
    want = np.any(np.abs(dist - radii[None, :]) < 0.3, axis=1)
    for j in range(len(static.x1)):
        d = np.hypot(*_to_segment(xs, ys, *(w[j] for w in static.walls)))
        want |= d < 0.3
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()


def _to_segment(xs, ys, x1, y1, x2, y2):
    sx, sy = x2 - x1, y2 - y1
    t = np.clip(((xs - x1) * sx + (ys - y1) * sy) / (sx * sx + sy * sy), 0.0, 1.0)
    return xs - (x1 + t * sx), ys - (y1 + t * sy)
