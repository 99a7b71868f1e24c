"""Movers tracked (T1)–(T4): a constant-velocity Kalman filter and the assignment, without Zenoh."""

import math

import numpy as np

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
