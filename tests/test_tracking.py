"""Movers tracked (T1)–(T4): a constant-velocity Kalman filter and the assignment, without Zenoh."""

import math

import numpy as np
import pytest

from apfnav.common.tracking import Tracker, TrackerConfig, transition


def walk(tracker: Tracker, movers: list[tuple[float, float, float, float]], scans: range, seed: int = 1, period=0.2):
    """Scans ``scans`` (indices) of movers (x0, y0, vx, vy) at 5 Hz with detection noise, in shuffled order;
    the confirmed tracks after the last."""
    rng = np.random.default_rng(seed)
    sigma = tracker.config.detection_sigma_m
    tracks = []
    for k in scans:
        t = k * period
        points = np.array([(x + vx * t, y + vy * t) for x, y, vx, vy in movers]).reshape(-1, 2)
        points = points[rng.permutation(len(points))] + rng.normal(0.0, sigma, points.shape)
        tracks = tracker.update(t, points[:, 0], points[:, 1])
    return tracks


def test_the_transition_is_constant_velocity_with_white_acceleration_noise():
    f, q = transition(0.2, 1.0)
    assert np.allclose(f @ np.array([1.0, 2.0, 0.5, -1.0]), [1.1, 1.8, 0.5, -1.0])
    assert np.allclose(q, q.T) and np.all(np.linalg.eigvalsh(q) >= -1e-15)
    assert math.isclose(q[2, 2], 0.04) and math.isclose(q[0, 2], 0.004)


def test_two_crossing_people_keep_their_ids_and_their_velocities_are_estimated():
    """Two movers crossing paths at 0.42 m/s (they meet at 4 s), detections shuffled each scan, five noise
    seeds: each track keeps its mover through the crossing; at 6 s its velocity is within 0.2 m/s, its
    position within 8 cm, its 1 s prediction within 0.3 m."""
    movers = [(0.0, 0.0, 0.3, 0.3), (0.0, 2.4, 0.3, -0.3)]
    for seed in range(1, 6):
        tracker = Tracker()
        walk(tracker, movers, range(3), seed=seed)
        start = {t.id: t.position for t in tracker.confirmed()}
        assert len(start) == 2
        at = [(x + 0.4 * vx, y + 0.4 * vy) for x, y, vx, vy in movers]  # where they were at the third scan
        mover_of = {i: min(range(2), key=lambda n: math.dist(p, at[n])) for i, p in start.items()}
        assert sorted(mover_of.values()) == [0, 1]
        tracks = walk(tracker, movers, range(3, 31), seed=seed + 100)
        assert {t.id for t in tracks} == set(start)
        for track in tracks:
            x, y, vx, vy = movers[mover_of[track.id]]
            assert math.dist(track.velocity, (vx, vy)) < 0.2
            assert math.dist(track.position, (x + 6.0 * vx, y + 6.0 * vy)) < 0.08
            assert math.dist(track.predicted(1.0), (x + 7.0 * vx, y + 7.0 * vy)) < 0.3


def test_clutter_is_not_reported_and_a_vanished_mover_s_track_ends():
    tracker = Tracker(TrackerConfig(max_misses=2))
    assert tracker.update(0.0, np.array([1.0]), np.array([1.0])) == []  # seen once: maybe clutter
    walk(tracker, [(3.0, 0.0, -0.2, 0.0)], range(1, 5))
    assert len(tracker.confirmed()) == 1
    for k in range(3):  # gone: missed three scans in a row
        tracker.update(1.0 + 0.2 * k, np.empty(0), np.empty(0))
    assert tracker.tracks == [] and tracker.confirmed() == []


def test_a_detection_outside_every_gate_starts_a_track_and_an_older_stamp_starts_afresh():
    tracker = Tracker()
    walk(tracker, [(0.0, 0.0, 0.2, 0.0)], range(5))
    tracker.update(1.0, np.array([0.2, 5.0]), np.array([0.0, 5.0]))
    assert len(tracker.tracks) == 2 and len(tracker.confirmed()) == 1
    tracker.update(0.0, np.array([1.0]), np.array([1.0]))  # a new episode
    assert len(tracker.tracks) == 1 and tracker.confirmed() == []


def _scan_returns(scenario_name: str, movers: tuple, x=1.0, y=2.5, theta=0.0, moving_all=True):
    """(T0)'s returns of one LDS-01 scan from (x, y, θ) of ``scenario_name``'s world plus ``movers``
    (xs, ys, radii), every return marked moving (or none)."""
    from apfnav.common.scan import scan_points
    from apfnav.common.scenario import load_scenario
    from apfnav.common.tracking import Returns
    from apfnav.services.sim.lidar import LidarModel

    scenario = load_scenario(scenario_name)
    scan = LidarModel(scenario).scan(0.0, x, y, theta, tuple(np.asarray(m, float) for m in movers))
    xs, ys, beam = scan_points(scan, x, y, theta, 3.0)
    sensor = (x + scan.offset_x_m * math.cos(theta), y + scan.offset_x_m * math.sin(theta))
    return Returns(xs, ys, beam, len(scan.ranges_m), np.full(len(xs), moving_all), sensor)


def test_a_person_seen_by_the_lidar_is_one_detection_at_its_centre():
    """(T0): a 0.25 m disc 1.5 m off, in LDS-01 noise: one disc, centred within 8 cm, radius within 5 cm."""
    from apfnav.common.tracking import detections

    cx, cy, radii = detections(_scan_returns("paper_no_obstacle", ([2.5], [3.0], [0.25])), TrackerConfig())
    assert len(cx) == 1
    assert math.hypot(cx[0] - 2.5, cy[0] - 3.0) < 0.08
    assert abs(radii[0] - 0.25) < 0.05


def test_walls_and_what_stands_still_are_no_detections():
    """(T0): a wall's long piece is wider than any person (in the corridor, all returns taken as moving, the
    only detection is its 0.2 m pillar at (4.0, 1.8)), and returns that do not move make none."""
    from apfnav.common.tracking import detections

    walls = _scan_returns("corridor_walls", ([], [], []), x=3.0, y=1.5)
    cx, cy, _ = detections(walls, TrackerConfig())
    assert len(walls.xs) > 50 and len(cx) == 1 and math.hypot(cx[0] - 4.0, cy[0] - 1.8) < 0.08
    still = _scan_returns("paper_no_obstacle", ([2.5], [3.0], [0.25]), moving_all=False)
    assert len(detections(still, TrackerConfig())[0]) == 0


def test_a_mover_about_to_cross_the_robot_s_way_is_nearer_than_it_stands():
    """(T5): crossing 1 m ahead at 0.3 m/s it will meet the robot driving at 0.26 m/s: its predicted
    clearance is below its present one, and the push is against going on (it passes behind the mover);
    walking away from the robot it counts as where it is."""
    from apfnav.common.tracking import predicted_clearances

    cfg = TrackerConfig()
    crossing = np.array([[1.0, -1.0, 0.0, 0.3, 0.25, 0.0]])
    clearance, nx, ny = predicted_clearances(0.0, 0.0, 0.26, 0.0, crossing, 0.0, cfg)
    present = math.hypot(1.0, 1.0) - 0.25 - cfg.margin_m
    assert clearance[0] < present - 0.3
    assert nx[0] < 0.0  # away from where it will be: back, so it passes behind
    leaving = np.array([[1.0, -1.0, 0.0, -0.3, 0.25, 0.0]])
    clearance, nx, ny = predicted_clearances(0.0, 0.0, 0.26, 0.0, leaving, 0.0, cfg)
    assert clearance[0] == pytest.approx(present)
    assert (nx[0], ny[0]) == pytest.approx((-1.0 / math.sqrt(2), 1.0 / math.sqrt(2)))


def test_dead_on_a_collision_course_the_push_leans_to_the_right():
    """(T5): head on, the miss is 0 and its direction noise: the normal leans to the right of the relative
    motion (for the robot going +x, towards −y), the same way for every robot."""
    from apfnav.common.tracking import predicted_clearances

    head_on = np.array([[1.0, 0.0, -0.3, 0.0, 0.25, 0.0]])
    _, nx, ny = predicted_clearances(0.0, 0.0, 0.26, 0.0, head_on, 0.0, TrackerConfig())
    assert ny[0] < -0.9


def test_tracks_standing_still_or_jumping_do_not_act_as_movers():
    """What pushes by (T5) is a confirmed track at a walking pace: a still one and one whose centre jumps
    faster than a person walks are left out (the message still carries every confirmed track)."""
    from apfnav.common.tracking import MoverTracks, Returns

    tracks = MoverTracks()
    for k in range(5):
        t = 0.2 * k
        # one still, one walking at 0.3 m/s, one jumping 0.6 m a scan (3 m/s): each a 9-return arc
        centres = [(1.0, 1.0), (2.0 + 0.06 * k, 1.0), (3.0 + 0.6 * k, 3.0)]
        xs, ys = [], []
        for cx, cy in centres:
            a = np.linspace(-1.2, 1.2, 9) - math.pi / 2  # the side facing the sensor below
            xs += list(cx + 0.25 * np.cos(a))
            ys += list(cy + 0.25 * np.sin(a))
        beam = np.concatenate([np.arange(9), 20 + np.arange(9), 40 + np.arange(9)])
        tracks.observe(t, Returns(np.array(xs), np.array(ys), beam, 360, np.ones(27, bool), (2.0, -1.0)))
    message = tracks.take()
    assert message is not None and len(message.tracks) >= 2
    from apfnav.common.codec import TRACKS, encode

    assert TRACKS.decode(encode(message)) == message  # what the planner puts on <ns>/tracks
    assert len(tracks.rows) == 1 and tracks.rows[0, 2] == pytest.approx(0.3, abs=0.1)
