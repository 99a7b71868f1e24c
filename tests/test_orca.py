"""The ORCA anchor (tools/bench/orca.py): RVO2 through pyrvo on the fleet scenarios' geometry."""

import math
import sys

import pytest

from apfnav.tools.bench.orca import MISSING_PYRVO, require_pyrvo, solve_with_orca

ORCA_EXTRA = "the orca extra (pip install 'apfnav[orca]')"


def circle(n: int, centre: tuple[float, float] = (3.5, 3.5), radius: float = 2.5):
    """``n`` robots evenly on a circle, each going to the antipodal point."""
    cx, cy = centre
    robots = []
    for k in range(n):
        c, s = math.cos(2 * math.pi * k / n), math.sin(2 * math.pi * k / n)
        robots.append((f"r{k + 1}", (cx + radius * c, cy + radius * s), (cx - radius * c, cy - radius * s)))
    return robots


def test_head_on_swap_both_arrive_without_touching():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    result = solve_with_orca([("r1", (1.0, 1.5), (5.0, 1.5)), ("r2", (5.0, 1.5), (1.0, 1.5))], radius_m=0.22)
    assert result.reached
    assert result.time_all_arrived_s is not None
    assert result.min_separation_m > 0
    # 3.95 m at 0.26 m/s is 15.2 s; the detour costs a little more.
    assert 15.0 < result.time_all_arrived_s < 30.0
    assert set(result.arrival_s) == {"r1", "r2"}
    assert result.time_all_arrived_s == max(result.arrival_s.values())
    assert result.steps == round(result.time_all_arrived_s / 0.02)


def test_eight_on_a_circle_reach_the_antipodes_without_touching():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    result = solve_with_orca(circle(8), radius_m=0.22)
    assert result.reached
    assert result.time_all_arrived_s is not None
    assert all(t is not None for t in result.arrival_s.values())
    assert result.min_separation_m > 0


def test_plain_orca_deadlocks_head_on_which_is_why_the_perturbation_is_there():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    result = solve_with_orca(
        [("r1", (1.0, 1.5), (5.0, 1.5)), ("r2", (5.0, 1.5), (1.0, 1.5))], perturbation=0.0, time_limit_s=30.0
    )
    assert not result.reached
    assert result.time_all_arrived_s is None
    assert result.arrival_s == {"r1": None, "r2": None}
    assert result.steps == 1500


def test_the_run_is_deterministic_for_a_seed():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    robots = [("r1", (1.0, 1.5), (5.0, 1.5)), ("r2", (5.0, 1.5), (1.0, 1.5))]
    assert solve_with_orca(robots, seed=3) == solve_with_orca(robots, seed=3)


def test_a_robot_at_its_goal_arrives_at_zero():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    result = solve_with_orca([("r1", (2.0, 2.0), (2.0, 2.0))])
    assert result.reached
    assert result.arrival_s == {"r1": 0.0}
    assert result.time_all_arrived_s == 0.0
    assert result.steps == 0
    assert result.min_separation_m == math.inf


def test_the_time_limit_ends_a_run_short_of_the_goal():
    pytest.importorskip("pyrvo", reason=ORCA_EXTRA)
    result = solve_with_orca([("r1", (0.0, 0.0), (10.0, 0.0))], time_limit_s=1.0)
    assert not result.reached
    assert result.arrival_s == {"r1": None}
    assert result.steps == 50


def test_names_must_be_unique():
    with pytest.raises(ValueError, match="unique"):
        solve_with_orca([("r1", (0.0, 0.0), (1.0, 0.0)), ("r1", (2.0, 0.0), (3.0, 0.0))])


def test_require_pyrvo_without_the_extra_says_so_in_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrvo", None)
    with pytest.raises(RuntimeError) as raised:
        require_pyrvo()
    assert str(raised.value) == "ORCA comparison needs the orca extra: pip install 'apfnav[orca]'"
    assert str(raised.value) == MISSING_PYRVO
    assert "\n" not in str(raised.value)
    with pytest.raises(RuntimeError, match="orca extra"):
        solve_with_orca([("r1", (0.0, 0.0), (1.0, 0.0))])
