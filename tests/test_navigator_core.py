"""The navigator's core: a goal's life (accept/reject, preempt, cancel, waypoints, abort, feedback), pure."""

import math

import pytest

from apfnav.common.messages import (
    GOAL_STATUS,
    CancelGoal,
    Goal,
    NavigationGoal,
    Odometry,
    RoutePlan,
    Twist,
    Waypoint,
)
from apfnav.common.scenario import load_scenario
from apfnav.services.navigator.core import (
    FEEDBACK_PERIOD_S,
    MEMBER_TIMEOUT_S,
    GoalCheck,
    Navigator,
    along_route,
)


def navigator(scenario="paper_obstacle"):
    world = load_scenario(scenario)
    return Navigator(GoalCheck.of_map(world.obstacle_map(), world.robot_radius))


def goal(*points, mode="stop", loops=1, n=1):
    return NavigationGoal(f"{n:032x}", [Waypoint(*p) if isinstance(p, tuple) else p for p in points], mode, loops)


def at(t, x, y, theta=0.0, v=0.0):
    return Odometry(t, x, y, theta, v)


def reached(t):
    """The controller's goal_reached answer to the odometry at ``t``."""
    return Twist(t, 0.0, 0.0, state="goal_reached")


def test_the_states_are_action_msgs_numbers():
    assert GOAL_STATUS == {"accepted": 1, "executing": 2, "canceling": 3, "succeeded": 4, "canceled": 5, "aborted": 6}


@pytest.mark.parametrize(
    ("point", "reason"),
    [
        ((9.0, 1.0), "(9, 1) is outside the workspace x 0..5.5, y 0..5 (the body, radius 0.2 m, must fit)"),
        ((0.1, 1.0), "outside the workspace"),  # the centre is inside, the body is not
        ((2.5, 2.75), "(2.5, 2.75) is inside an obstacle (the body would overlap it by 0.700 m)"),
    ],
)
def test_a_goal_that_cannot_be_driven_to_is_rejected_with_why_and_the_active_goal_goes_on(point, reason):
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    response, update = nav.submit(goal(point, n=2), 1.0)
    assert not response.accepted and reason in response.reason
    assert update.result is None and not update.target_changed
    assert nav.active.goal.goal_id == f"{1:032x}" and (nav.target.x, nav.target.y) == (4.0, 4.5)


def test_a_reused_goal_id_is_rejected():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=7), 0.0)
    assert nav.submit(goal((3.0, 4.5), n=7), 1.0)[0].reason == f"goal id {7:032x} was used before"
    again, update = nav.submit(goal((4.0, 4.5), n=7), 1.5)  # the same goal asked again: a lost reply
    assert again.accepted and update.result is None and not update.target_changed
    nav.cancel(CancelGoal(), 2.0)
    assert not nav.submit(goal((3.0, 4.5), n=7), 3.0)[0].accepted  # an ended goal's id too


def test_a_new_goal_preempts_the_active_one_which_ends_canceled():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    response, update = nav.submit(goal((1.0, 4.0), n=2), 3.0)
    assert response.accepted and update.target_changed and (update.target.x, update.target.y) == (1.0, 4.0)
    assert (update.result.goal_id, update.result.state) == (f"{1:032x}", "canceled")
    assert update.result.reason == f"preempted by goal {2:032x}" and update.result.navigation_time_s == 3.0


def test_cancel_ends_the_goal_and_leaves_the_robot_without_a_target():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    wrong, update = nav.cancel(CancelGoal(f"{9:032x}"), 1.0)
    assert wrong.canceled == [] and "is not the active one" in wrong.reason and update.result is None
    response, update = nav.cancel(CancelGoal(f"{1:032x}"), 2.0)
    assert response.canceled == [f"{1:032x}"] and update.result.state == "canceled"
    assert update.target_changed and update.target.status == "canceled" and not nav.target.drives
    assert nav.cancel(CancelGoal(), 3.0)[0].reason == "no goal is active"


def test_stop_waypoints_are_reached_held_for_their_wait_and_the_last_succeeds():
    nav = navigator("paper_no_obstacle")
    nav.submit(goal(Waypoint(2.0, 1.0, wait_s=1.0), Waypoint(3.0, 2.0, theta=1.57), n=1), 0.0)
    nav.on_odom(at(5.0, 2.01, 1.0))
    assert nav.on_command(reached(5.0)).target_changed is False  # reached: held for 1 s
    assert nav.active.results[0].reached_at_s == 5.0 and nav.active.results[0].error_m == pytest.approx(0.01)
    assert not nav.on_odom(at(5.5, 2.01, 1.0)).target_changed
    moved_on = nav.on_odom(at(6.0, 2.01, 1.0))
    assert moved_on.target_changed and (moved_on.target.x, moved_on.target.y, moved_on.target.theta) == (3.0, 2.0, 1.57)
    # The previous waypoint's goal_reached, still in flight, does not count here: it answers an odometry
    # from before the switch, and the robot is not at the new waypoint either.
    assert nav.on_command(reached(5.98)).result is None and nav.on_command(reached(6.02)).result is None
    nav.on_odom(at(12.0, 3.0, 2.02, 1.57))
    done = nav.on_command(reached(12.0))
    assert done.result.state == "succeeded" and done.target_changed and done.target.status == "succeeded"
    assert [w.reached_at_s for w in done.result.waypoints] == [5.0, 12.0] and done.result.navigation_time_s == 12.0


def test_through_waypoints_are_passed_without_stopping_and_loops_repeat_the_list():
    nav = navigator("paper_no_obstacle")
    nav.submit(goal((2.0, 1.0), (3.0, 1.0), mode="through", loops=2, n=1), 0.0)
    assert nav.target.theta is None
    passed = nav.on_odom(at(1.0, 1.75, 1.1, v=0.26))  # within 0.3 m: passed at speed
    assert passed.target_changed and (passed.target.x, passed.target.y) == (3.0, 1.0)
    for t, x in ((2.0, 2.8), (3.0, 1.9)):
        nav.on_odom(at(t, x, 1.0, v=0.26))
    assert nav.active.index == 3  # (2, 1) the second time round
    nav.on_odom(at(4.0, 3.0, 1.0))
    assert nav.on_command(reached(4.0)).result.state == "succeeded"


def test_a_stall_or_an_unreachable_goal_aborts_with_the_controllers_reason():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    nav.on_odom(at(8.0, 2.0, 2.0))
    update = nav.on_command(Twist(8.0, 0.0, 0.0, state="unreachable", detail="no route: the goal is walled in"))
    assert update.result.state == "aborted" and update.result.reason == "unreachable: no route: the goal is walled in"
    assert update.target.status == "aborted" and nav.active is None


def test_a_member_gone_briefly_is_a_recovery_and_gone_too_long_aborts():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    nav.on_odom(at(1.0, 1.0, 1.0))
    nav.on_member("apf", False, 1.0)
    nav.on_odom(at(5.0, 1.0, 1.0))
    nav.on_member("apf", True, 5.0)
    assert nav.on_odom(at(20.0, 1.0, 1.0)).result is None and nav.feedback(at(20.0, 1.0, 1.0)).recoveries == 1
    nav.on_member("lyapunov", False, 20.0)
    assert nav.on_odom(at(20.0 + MEMBER_TIMEOUT_S - 0.1, 1.0, 1.0)).result is None
    update = nav.on_odom(at(20.0 + MEMBER_TIMEOUT_S, 1.0, 1.0))
    assert update.result.state == "aborted" and update.result.reason == "lyapunov gone for 10 s"


def test_feedback_comes_every_fifth_of_a_second_with_the_distance_left_shrinking():
    nav = navigator("paper_no_obstacle")
    nav.submit(goal((4.0, 1.0), (4.0, 3.0), n=1), 0.0)
    feedback = []
    for k in range(101):  # 2 s at 50 Hz, driving along y = 1 at 0.25 m/s
        t = k * 0.02
        if (update := nav.on_odom(at(t, 1.0 + 0.25 * t, 1.0, v=0.25))).feedback is not None:
            feedback.append(update.feedback)
    assert [round(f.stamp, 2) for f in feedback] == [round(i * FEEDBACK_PERIOD_S, 2) for i in range(11)]
    first, last = feedback[0], feedback[-1]
    assert first.distance_remaining_m == pytest.approx(3.0 + 2.0)  # to (4, 1), then the leg to (4, 3)
    assert last.distance_remaining_m == pytest.approx(2.5 + 2.0)
    assert last.navigation_time_s == pytest.approx(2.0) and last.estimated_time_remaining_s == pytest.approx(4.5 / 0.25)
    assert all(b.distance_remaining_m < a.distance_remaining_m for a, b in zip(feedback, feedback[1:], strict=False))


def test_the_distance_left_follows_the_planners_route_to_the_current_waypoint():
    route = RoutePlan(stamp=0.0, version=1, mode="route", xs=[1.0, 1.0, 3.0], ys=[1.0, 3.0, 3.0], length_m=4.0)
    assert along_route(1.0, 2.0, route) == pytest.approx(3.0)
    nav = navigator("paper_no_obstacle")
    nav.submit(goal((3.0, 3.0), n=1), 0.0)
    nav.on_route(route)
    assert nav.feedback(at(0.0, 1.1, 1.0)).distance_remaining_m == pytest.approx(0.1 + 4.0)
    assert math.isclose(nav.feedback(at(0.2, 3.0, 2.9)).distance_remaining_m, 0.1)


def test_the_world_ending_first_aborts_the_goal():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    update = nav.end_episode("collision with obstacle 0", 12.0)
    assert update.result.state == "aborted" and update.result.reason == "collision with obstacle 0"
    assert nav.end_episode("timeout", 13.0).result is None


def test_a_new_goal_sent_to_a_stalled_robot_is_not_aborted_by_the_old_goals_verdict_in_flight():
    nav = navigator()
    nav.submit(goal((4.0, 4.5), n=1), 0.0)
    nav.on_odom(at(5.0, 2.0, 2.0))
    nav.submit(goal((1.0, 4.0), n=2), 5.0)
    stalled = Twist(5.0, 0.0, 0.0, state="stalled", detail="local minimum")  # answers the odometry at 5.0
    assert nav.on_command(stalled).result is None and nav.active.goal.goal_id == f"{2:032x}"
    nav.on_odom(at(5.02, 2.0, 2.0))
    later = nav.on_command(Twist(5.02, 0.0, 0.0, state="stalled", detail="local minimum"))
    assert later.result.state == "aborted" and later.result.goal_id == f"{2:032x}"


def test_a_goal_too_long_to_list_is_refused_and_a_maximal_one_round_trips_its_codec():
    from apfnav.common.codec import NAVIGATION_GOAL, NAVIGATION_RESULT, encode
    from apfnav.common.messages import NavigationResult, WaypointResult
    from apfnav.services.navigator.core import MAX_POINTS

    nav = navigator("paper_no_obstacle")
    points = [Waypoint(1.0 + (i % 30) * 0.1, 1.0 + (i // 30) % 30 * 0.1, 0.5, 1.0, 0.05) for i in range(MAX_POINTS)]
    maximal = NavigationGoal(f"{1:032x}", points)
    assert NAVIGATION_GOAL.decode(encode(maximal)) == maximal
    result = NavigationResult(f"{1:032x}", "succeeded", 1e6, 1e6, "x" * 512, [WaypointResult(1e6, 0.04)] * MAX_POINTS)
    assert NAVIGATION_RESULT.decode(encode(result)) == result
    response, _ = nav.submit(NavigationGoal(f"{2:032x}", points[:10], loops=1001), 0.0)
    assert response.reason == f"10 waypoints x 1001 loops is over {MAX_POINTS} points to drive to"


def test_a_goal_while_a_member_has_long_been_gone_is_refused_and_a_long_reason_is_cut():
    nav = navigator()
    nav.on_member("apf", False, 0.0)
    response, _ = nav.submit(goal((4.0, 4.5), n=1), MEMBER_TIMEOUT_S)
    assert response.reason == "apf gone for 10 s or more: nobody to drive the robot"
    nav.on_member("apf", True, 11.0)
    nav.submit(goal((4.0, 4.5), n=2), 11.0)
    assert len(nav.end_episode("x" * 600, 12.0).result.reason) == 512


def test_an_odometry_kept_from_the_last_episode_is_never_answered_in_the_next():
    """The last episode's final odometry (the sim re-puts it at rest) waits for a target that never
    comes; once the next episode begins it must not be answered under that episode's targets."""
    from apfnav.common.episode import TargetPairing

    pairing = TargetPairing()
    step = lambda decided, status="executing": Goal(x=1.0, y=1.0, status=status, decided_s=decided, lockstep=True)  # noqa: E731
    assert pairing.on_target(step(-1.0)) is None
    assert pairing.on_odom(Odometry(0.0, 0.0, 0.0, 0.0)) is not None
    assert pairing.on_target(step(0.0)) is None
    assert pairing.on_odom(Odometry(0.02, 0.0, 0.0, 0.0)) is not None
    assert pairing.on_target(step(0.02, "succeeded")) is None
    assert pairing.on_odom(Odometry(0.02, 0.0, 0.0, 0.0)) is None  # the final odometry at rest: kept
    assert pairing.on_target(step(-1.0)) is None  # the next episode's first target ...
    released = pairing.on_odom(Odometry(0.0, 0.0, 0.0, 0.0))  # ... and its odometry 0
    assert released is not None and released[0].stamp == 0.0
    assert pairing.on_target(step(0.0)) is None  # the last episode's final odometry is gone
