"""Nav2's navigation actions on the rmw_zenoh wire: their types, entities and goal table (pure).

docs/ros2-wire.md, "Services and actions", turned into functions:

- :func:`register_action_types` registers nav2_msgs' NavigateToPose, NavigateThroughPoses and
  FollowWaypoints (Jazzy) and action_msgs' CancelGoal in rosbags' typestore from their ``.action``
  / ``.srv`` text, with the parts an action lowers to (``_SendGoal``, ``_GetResult``,
  ``_FeedbackMessage``) and each service's REP 2011 composite (request, response, event), so
  :func:`~apfnav.services.ros2_bridge.wire.type_hash` gives the hashes rmw_zenoh's keys carry;
- :func:`action_entities` names an action's five entities (three services, two topics);
- :class:`ActionGoals` is rcl_action's goal state machine: accept, execute, cancel (with its
  return codes), finish, the status array and the result kept for ``result_timeout``;
- the ``*_goal`` / ``feedback_of`` / ``result_of`` functions map Nav2's messages to apfnav's
  navigator messages and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.base import Nodetype

from apfnav.common.messages import NavigationFeedback, NavigationGoal, NavigationResult, Waypoint
from apfnav.services.ros2_bridge.mapping import POSE_STAMPED, pose_stamped, ros_time, ros_time_ns, yaw_of
from apfnav.services.ros2_bridge.wire import QOS_RELIABLE_10, typestore

#: Status topic QoS: reliable, transient-local, keep-last 1 (rcl_action's default).
QOS_STATUS = ":1:,1:,:,:,,"
CANCEL_GOAL = "action_msgs/srv/CancelGoal"
GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray"

# action_msgs/msg/GoalStatus.status
UNKNOWN, ACCEPTED, EXECUTING, CANCELING, SUCCEEDED, CANCELED, ABORTED = range(7)
TERMINAL = frozenset({SUCCEEDED, CANCELED, ABORTED})
# action_msgs/srv/CancelGoal return_code
ERROR_NONE, ERROR_REJECTED, ERROR_UNKNOWN_GOAL_ID, ERROR_GOAL_TERMINATED = range(4)
#: rcl_action's default: a finished goal's result is kept this long (from its end), then forgotten.
RESULT_TIMEOUT_S = 10.0

_POSES = f"{POSE_STAMPED}[] poses"
_NAV_FEEDBACK = (
    f"{POSE_STAMPED} current_pose\n"
    "builtin_interfaces/msg/Duration navigation_time\n"
    "builtin_interfaces/msg/Duration estimated_time_remaining\n"
    "int16 number_of_recoveries\n"
    "float32 distance_remaining"
)
#: The Jazzy ``.action`` definitions (nav2_msgs 1.3), field types written in full for rosbags.
ACTION_TEXT = {
    "nav2_msgs/action/NavigateToPose": (
        f"{POSE_STAMPED} pose\nstring behavior_tree",
        "uint16 NONE=0\nuint16 UNKNOWN=9000\nuint16 error_code\nstring error_msg",
        _NAV_FEEDBACK,
    ),
    "nav2_msgs/action/NavigateThroughPoses": (
        f"{_POSES}\nstring behavior_tree",
        "uint16 NONE=0\nuint16 UNKNOWN=9100\nuint16 error_code\nstring error_msg",
        _NAV_FEEDBACK + "\nint16 number_of_poses_remaining",
    ),
    "nav2_msgs/action/FollowWaypoints": (
        f"uint32 number_of_loops\nuint32 goal_index\n{_POSES}",
        "nav2_msgs/msg/MissedWaypoint[] missed_waypoints\n"
        "uint16 NONE=0\nuint16 UNKNOWN=600\nuint16 TASK_EXECUTOR_FAILED=601\nuint16 error_code\nstring error_msg",
        "uint32 current_waypoint",
    ),
}
_EXTRA_TEXT = {
    "nav2_msgs/msg/MissedWaypoint": f"uint32 index\n{POSE_STAMPED} goal\nuint16 error_code",
    f"{CANCEL_GOAL}_Request": "action_msgs/msg/GoalInfo goal_info",
    f"{CANCEL_GOAL}_Response": (
        "int8 ERROR_NONE=0\nint8 ERROR_REJECTED=1\nint8 ERROR_UNKNOWN_GOAL_ID=2\nint8 ERROR_GOAL_TERMINATED=3\n"
        "int8 return_code\naction_msgs/msg/GoalInfo[] goals_canceling"
    ),
}


def _unsrv(kind: Any) -> Any:
    """A field type as parsed, with rosbags' ``/srv/msg/`` (it inserts ``msg``) back to ``/srv/``."""
    node, detail = kind
    if node == Nodetype.NAME:
        return node, detail.replace("/srv/msg/", "/srv/")
    if node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return node, (_unsrv(detail[0]), detail[1])
    return kind


def _register(name: str, text: str) -> None:
    """One message under ``name`` (rosbags would re-key a ``/srv/`` name and the ``/srv/`` types it
    names: keep ours, docs/ros2-wire.md)."""
    store = typestore()
    if name not in store.fielddefs:
        ((constants, fields),) = get_types_from_msg(text, name).values()
        store.register({name: (constants, [(field_name, _unsrv(kind)) for field_name, kind in fields])})


def _register_service(name: str) -> None:
    """A service's REP 2011 composite (its request and response registered first)."""
    _register(
        f"{name}_Event",
        f"service_msgs/msg/ServiceEventInfo info\n{name}_Request[<=1] request\n{name}_Response[<=1] response",
    )
    _register(name, f"{name}_Request request_message\n{name}_Response response_message\n{name}_Event event_message")


@cache
def register_action_types() -> None:
    """Register every type above in the bridge's typestore (once).

    ServiceEventInfo's ``char[16] client_gid`` is ``uint8`` in ROS 2 IDL, and hashes so; rosbags
    reads it as ``char`` (one byte either way on the wire), so it is corrected before any service
    hash is taken."""
    store = typestore()
    constants, fields = store.fielddefs["service_msgs/msg/ServiceEventInfo"]
    uint8_gid = (Nodetype.ARRAY, ((Nodetype.BASE, ("uint8", 0)), 16))
    store.fielddefs["service_msgs/msg/ServiceEventInfo"] = (
        constants,
        [(name, uint8_gid if name == "client_gid" else kind) for name, kind in fields],
    )
    for name, text in _EXTRA_TEXT.items():
        _register(name, text)
    _register_service(CANCEL_GOAL)
    for action, (goal, result, feedback) in ACTION_TEXT.items():
        _register(f"{action}_Goal", goal)
        _register(f"{action}_Result", result)
        _register(f"{action}_Feedback", feedback)
        _register(f"{action}_SendGoal_Request", f"unique_identifier_msgs/msg/UUID goal_id\n{action}_Goal goal")
        _register(f"{action}_SendGoal_Response", "bool accepted\nbuiltin_interfaces/msg/Time stamp")
        _register(f"{action}_GetResult_Request", "unique_identifier_msgs/msg/UUID goal_id")
        _register(f"{action}_GetResult_Response", f"int8 status\n{action}_Result result")
        _register(f"{action}_FeedbackMessage", f"unique_identifier_msgs/msg/UUID goal_id\n{action}_Feedback feedback")
        _register_service(f"{action}_SendGoal")
        _register_service(f"{action}_GetResult")


@dataclass(frozen=True)
class ActionEntity:
    """One of an action's five entities: its name under the action, kind, type on the wire, token QoS."""

    suffix: str
    kind: str  # "SS" (a service server) or "MP" (a publisher)
    ros_type: str
    qos: str
    request_type: str | None = None  # a service's request (what its queries carry)
    response_type: str | None = None


def action_entities(action_type: str) -> dict[str, ActionEntity]:
    """``send_goal``, ``cancel_goal``, ``get_result`` (services), ``feedback``, ``status`` (topics)."""
    return {
        "send_goal": ActionEntity(
            "_action/send_goal",
            "SS",
            f"{action_type}_SendGoal",
            QOS_RELIABLE_10,
            f"{action_type}_SendGoal_Request",
            f"{action_type}_SendGoal_Response",
        ),
        "cancel_goal": ActionEntity(
            "_action/cancel_goal",
            "SS",
            CANCEL_GOAL,
            QOS_RELIABLE_10,
            f"{CANCEL_GOAL}_Request",
            f"{CANCEL_GOAL}_Response",
        ),
        "get_result": ActionEntity(
            "_action/get_result",
            "SS",
            f"{action_type}_GetResult",
            QOS_RELIABLE_10,
            f"{action_type}_GetResult_Request",
            f"{action_type}_GetResult_Response",
        ),
        "feedback": ActionEntity("_action/feedback", "MP", f"{action_type}_FeedbackMessage", QOS_RELIABLE_10),
        "status": ActionEntity("_action/status", "MP", GOAL_STATUS_ARRAY, QOS_STATUS),
    }


#: apfnav's action servers: the name (under the robot's namespace), the Nav2 type, the mission mode.
NAVIGATION_ACTIONS = {
    "navigate_to_pose": "nav2_msgs/action/NavigateToPose",
    "navigate_through_poses": "nav2_msgs/action/NavigateThroughPoses",
    "follow_waypoints": "nav2_msgs/action/FollowWaypoints",
}


# -- the goal table (rcl_action's goal state machine) ---------------------------------------------
@dataclass
class ActionGoal:
    """One goal of an action server: its id, accept stamp (ns), status and, once ended, its result."""

    uuid: bytes
    accepted_ns: int
    status: int = ACCEPTED
    result: NavigationResult | None = None
    ended_s: float | None = None  # the server's clock when it ended (for the result timeout)


@dataclass
class ActionGoals:
    """The goals of one action server, by 16-byte UUID (docs/ros2-wire.md, "An action on the wire")."""

    result_timeout_s: float = RESULT_TIMEOUT_S
    goals: dict[bytes, ActionGoal] = field(default_factory=dict)

    def accept(self, uuid: bytes, accepted_ns: int) -> ActionGoal:
        goal = ActionGoal(uuid, accepted_ns, EXECUTING)  # apfnav's navigator executes a goal at once
        self.goals[uuid] = goal
        return goal

    def cancel(self, uuid: bytes, stamp_ns: int) -> tuple[int, list[ActionGoal]]:
        """rcl_action's cancel request: (return code, the goals to cancel), which move to CANCELING."""
        everything = uuid == bytes(16)
        if not everything and stamp_ns == 0:
            goal = self.goals.get(uuid)
            if goal is None:
                return ERROR_UNKNOWN_GOAL_ID, []
            if goal.status not in (ACCEPTED, EXECUTING):
                return ERROR_GOAL_TERMINATED, []
            chosen = [goal]
        else:
            chosen = [
                g
                for g in self.goals.values()
                if g.status in (ACCEPTED, EXECUTING)
                and ((everything and stamp_ns == 0) or g.accepted_ns <= stamp_ns or g.uuid == uuid)
            ]
        for goal in chosen:
            goal.status = CANCELING
        return ERROR_NONE, chosen

    def finish(self, uuid: bytes, result: NavigationResult, now_s: float) -> ActionGoal | None:
        """The navigator ended the goal: SUCCEEDED, CANCELED or ABORTED (None: not this server's, or over)."""
        goal = self.goals.get(uuid)
        if goal is None or goal.status in TERMINAL:
            return None
        goal.status = {"succeeded": SUCCEEDED, "canceled": CANCELED}.get(result.state, ABORTED)
        goal.result, goal.ended_s = result, now_s
        return goal

    def expire(self, now_s: float) -> list[ActionGoal]:
        """Forget results kept longer than the result timeout (their get_result then answers UNKNOWN)."""
        old = [g for g in self.goals.values() if g.ended_s is not None and now_s - g.ended_s > self.result_timeout_s]
        for goal in old:
            del self.goals[goal.uuid]
        return old


# -- Nav2 messages ⇄ apfnav's navigator messages ----------------------------------------------------
def goal_id_of(uuid: bytes) -> str:
    """A ROS goal UUID as apfnav's goal id (32 lowercase hex digits): one id on both sides."""
    return bytes(uuid).hex()


def _waypoint(pose: Any, with_heading: bool) -> Waypoint:
    position, q = pose.pose.position, pose.pose.orientation
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    theta = yaw_of(q) if with_heading and norm > 1e-9 else None  # an all-zero quaternion: no heading
    return Waypoint(x=float(position.x), y=float(position.y), theta=theta)


def navigation_goal(action_type: str, goal: Any, uuid: bytes) -> NavigationGoal:
    """The navigator's goal for a Nav2 goal: NavigateToPose one pose (its heading kept), NavigateThroughPoses
    ``through`` the poses, FollowWaypoints ``stop`` at each (from ``goal_index``, ``number_of_loops``
    extra rounds). Not validated: the caller decodes it through the navigator's codec before it is sent."""
    goal_id = goal_id_of(uuid)
    if action_type.endswith("/NavigateToPose"):
        return NavigationGoal(goal_id=goal_id, waypoints=[_waypoint(goal.pose, True)])
    if action_type.endswith("/NavigateThroughPoses"):
        return NavigationGoal(goal_id=goal_id, waypoints=[_waypoint(p, False) for p in goal.poses], mode="through")
    poses = list(goal.poses)[int(goal.goal_index) :]
    return NavigationGoal(
        goal_id=goal_id,
        waypoints=[_waypoint(p, False) for p in poses],
        mode="stop",
        loops=int(goal.number_of_loops) + 1,
    )


def _duration(seconds: float | None) -> Any:
    total = ros_time(max(0.0, seconds or 0.0))
    return typestore().types["builtin_interfaces/msg/Duration"](sec=total.sec, nanosec=total.nanosec)


def feedback_message(action_type: str, uuid: bytes, feedback: NavigationFeedback, frame_id: str) -> Any:
    """``<A>_FeedbackMessage`` of the navigator's feedback."""
    types = typestore().types
    uuid_msg = _uuid(uuid)
    if action_type.endswith("/FollowWaypoints"):
        body = types[f"{action_type}_Feedback"](current_waypoint=feedback.waypoint)
    else:
        fields = {
            "current_pose": pose_stamped(feedback.x, feedback.y, feedback.theta, feedback.stamp, frame_id),
            "navigation_time": _duration(feedback.navigation_time_s),
            "estimated_time_remaining": _duration(feedback.estimated_time_remaining_s),
            "number_of_recoveries": min(feedback.recoveries, 32767),
            "distance_remaining": feedback.distance_remaining_m,
        }
        if action_type.endswith("/NavigateThroughPoses"):
            fields["number_of_poses_remaining"] = min(feedback.waypoints - feedback.waypoint, 32767)
        body = types[f"{action_type}_Feedback"](**fields)
    return types[f"{action_type}_FeedbackMessage"](goal_id=uuid_msg, feedback=body)


def result_response(action_type: str, status: int, result: NavigationResult | None) -> Any:
    """``<A>_GetResult_Response``: the status and Nav2's result (error 0 unless aborted; the reason in
    ``error_msg``; FollowWaypoints lists the waypoints not reached)."""
    types = typestore().types
    result_type = f"{action_type}_Result"
    unknown = {"NavigateToPose": 9000, "NavigateThroughPoses": 9100, "FollowWaypoints": 600}[action_type.split("/")[-1]]
    code = unknown if status == ABORTED else 0
    reason = result.reason if result is not None else ""
    fields: dict[str, Any] = {"error_code": code, "error_msg": reason}
    if action_type.endswith("/FollowWaypoints"):
        missed = [
            types["nav2_msgs/msg/MissedWaypoint"](
                index=i, goal=pose_stamped(0.0, 0.0, 0.0, 0.0, ""), error_code=unknown
            )
            for i, w in enumerate(result.waypoints if result is not None else [])
            if w.reached_at_s is None and status == ABORTED
        ]
        fields["missed_waypoints"] = missed
    return types[f"{action_type}_GetResult_Response"](status=status, result=types[result_type](**fields))


def _uuid(uuid: bytes) -> Any:
    return typestore().types["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(bytes(uuid), dtype=np.uint8).copy())


def _goal_info(goal: ActionGoal) -> Any:
    return typestore().types["action_msgs/msg/GoalInfo"](goal_id=_uuid(goal.uuid), stamp=ros_time_ns(goal.accepted_ns))


def status_array(goals: ActionGoals) -> Any:
    """``action_msgs/msg/GoalStatusArray`` of every goal the server knows, in acceptance order."""
    types = typestore().types
    statuses = [
        types["action_msgs/msg/GoalStatus"](goal_info=_goal_info(g), status=g.status) for g in goals.goals.values()
    ]
    return types[GOAL_STATUS_ARRAY](status_list=statuses)


def cancel_response(code: int, canceled: list[ActionGoal]) -> Any:
    """``CancelGoal_Response``: the return code and the goals moving to CANCELING."""
    return typestore().types[f"{CANCEL_GOAL}_Response"](
        return_code=code, goals_canceling=[_goal_info(g) for g in canceled]
    )


def uuid_of(message: Any) -> bytes:
    """The 16 bytes of a unique_identifier_msgs/UUID."""
    return bytes(np.asarray(message.uuid, dtype=np.uint8))
