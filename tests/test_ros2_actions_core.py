"""Nav2's actions as apfnav serves them, without a network: type hashes and bytes against
docs/ros2-wire.md, rcl_action's goal state machine, and the mapping to the navigator's messages."""

import re
from pathlib import Path

import pytest

pytest.importorskip("rosbags", reason="the ros2 extra (pip install 'apfnav[ros2]')")

from apfnav.common.messages import NavigationResult, WaypointResult
from apfnav.services.ros2_bridge import actions, wire

DOC = (Path(__file__).parents[1] / "docs" / "ros2-wire.md").read_text()


def test_every_action_type_hashes_as_the_wire_document_s_table_says():
    actions.register_action_types()
    table = dict(re.findall(r"^\| (\S+/\S+/\S+) \| `(RIHS01_[0-9a-f]{64})` \|$", DOC, re.M))
    served = {
        e.ros_type for kind in actions.NAVIGATION_ACTIONS.values() for e in actions.action_entities(kind).values()
    }
    assert len(served) == 11 and served <= set(table)
    assert {name: wire.type_hash(name) for name in served} == {name: table[name] for name in served}


def test_a_send_goal_request_serializes_to_the_document_s_97_bytes():
    import numpy as np

    actions.register_action_types()
    block = DOC.split("### Byte example: NavigateToPose_SendGoal_Request")[1].split("```")[1]
    expected = bytes.fromhex("".join(line[6:] for line in block.strip().splitlines()))
    from apfnav.services.ros2_bridge.mapping import pose_stamped

    t = wire.typestore().types
    a = "nav2_msgs/action/NavigateToPose"
    goal = t[f"{a}_Goal"](pose=pose_stamped(1.5, 0.5, 0.0, 0.0, "map"), behavior_tree="")
    uuid = t["unique_identifier_msgs/msg/UUID"](uuid=np.arange(1, 17, dtype=np.uint8))
    request = t[f"{a}_SendGoal_Request"](goal_id=uuid, goal=goal)
    assert len(expected) == 97 and wire.serialize(request, f"{a}_SendGoal_Request") == expected
    back = wire.deserialize(expected, f"{a}_SendGoal_Request")
    nav = actions.navigation_goal(a, back.goal, actions.uuid_of(back.goal_id))
    assert nav.goal_id == bytes(range(1, 17)).hex() and (nav.waypoints[0].x, nav.waypoints[0].y) == (1.5, 0.5)
    assert nav.waypoints[0].theta == 0.0 and nav.mode == "stop"


def test_cancel_follows_rcl_action_return_codes_and_only_live_goals_move_to_canceling():
    goals = actions.ActionGoals()
    a, b, c = (bytes([i]) * 16 for i in (1, 2, 3))
    goals.accept(a, 100)
    goals.accept(b, 200)
    goals.accept(c, 300)
    assert goals.cancel(bytes([9]) * 16, 0) == (actions.ERROR_UNKNOWN_GOAL_ID, [])
    code, chosen = goals.cancel(a, 0)
    assert code == actions.ERROR_NONE and [g.uuid for g in chosen] == [a] and goals.goals[a].status == actions.CANCELING
    assert goals.cancel(a, 0) == (actions.ERROR_GOAL_TERMINATED, [])  # already canceling
    code, chosen = goals.cancel(bytes(16), 250)  # id 0, stamp t: those accepted at or before t
    assert code == actions.ERROR_NONE and [g.uuid for g in chosen] == [b]
    ended = NavigationResult(goal_id=c.hex(), state="succeeded", stamp=3.0, navigation_time_s=1.0)
    assert goals.finish(c, ended, now_s=10.0).status == actions.SUCCEEDED
    assert goals.finish(c, ended, now_s=11.0) is None  # over once
    assert goals.cancel(c, 0) == (actions.ERROR_GOAL_TERMINATED, [])
    assert goals.cancel(bytes(16), 0) == (actions.ERROR_NONE, [])  # nothing cancelable left: code 0, empty
    assert [g.uuid for g in goals.expire(now_s=10.0 + actions.RESULT_TIMEOUT_S + 0.1)] == [c]
    assert goals.cancel(c, 0) == (actions.ERROR_UNKNOWN_GOAL_ID, [])


@pytest.mark.parametrize(
    ("state", "status", "code"),
    [("succeeded", actions.SUCCEEDED, 0), ("canceled", actions.CANCELED, 0), ("aborted", actions.ABORTED, 600)],
)
def test_a_navigator_result_ends_the_goal_with_nav2_s_status_and_error_code(state, status, code):
    actions.register_action_types()
    goals, uuid = actions.ActionGoals(), bytes([7]) * 16
    goals.accept(uuid, 1)
    points = [WaypointResult(reached_at_s=2.0, error_m=0.01), WaypointResult()]
    result = NavigationResult(
        goal_id=uuid.hex(),
        state=state,
        stamp=5.0,
        navigation_time_s=5.0,
        reason="stalled" * (state == "aborted"),
        waypoints=points,
    )
    goal = goals.finish(uuid, result, 0.0)
    response = actions.result_response("nav2_msgs/action/FollowWaypoints", goal.status, goal.result)
    assert response.status == status and response.result.error_code == code
    assert [m.index for m in response.result.missed_waypoints] == ([1] if state == "aborted" else [])
    assert response.result.error_msg == result.reason


def test_through_poses_and_follow_waypoints_map_to_the_navigator_s_modes():
    actions.register_action_types()
    from apfnav.services.ros2_bridge.mapping import pose_stamped

    t = wire.typestore().types
    poses = [pose_stamped(float(i), 0.0, 1.0, 0.0, "map") for i in range(3)]
    through = actions.navigation_goal(
        "nav2_msgs/action/NavigateThroughPoses",
        t["nav2_msgs/action/NavigateThroughPoses_Goal"](poses=poses, behavior_tree=""),
        bytes(16),
    )
    assert through.mode == "through" and [w.x for w in through.waypoints] == [0.0, 1.0, 2.0]
    assert all(w.theta is None for w in through.waypoints)
    follow = actions.navigation_goal(
        "nav2_msgs/action/FollowWaypoints",
        t["nav2_msgs/action/FollowWaypoints_Goal"](number_of_loops=2, goal_index=1, poses=poses),
        bytes(16),
    )
    assert follow.mode == "stop" and follow.loops == 3 and [w.x for w in follow.waypoints] == [1.0, 2.0]
