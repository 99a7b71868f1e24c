"""Nav2's navigation action servers and RViz's ``goal_pose``, served by ``apfnav ros2`` for the navigator.

Each :class:`ActionServer` (``navigate_to_pose``, ``navigate_through_poses``, ``follow_waypoints``
under the robot's ROS namespace) is the five entities of docs/ros2-wire.md, "An action on the
wire": a goal sent on ``send_goal`` becomes a :class:`~apfnav.common.messages.NavigationGoal` with
the same id asked of the navigator (``<ns>/navigate/goal``), accepted or rejected by it; a cancel
asks ``<ns>/navigate/cancel``; the navigator's feedback and results (``<ns>/navigate/feedback``,
``<ns>/navigate/result``) become the action's feedback, status and held ``get_result`` replies. The
navigator decides; this is its translator. A goal sent any other way (``apfnav goal``, another
action) preempts an action's goal, which then ends CANCELED, as the navigator says.

:class:`GoalPoseListener` turns each PoseStamped on ``goal_pose`` into a NavigateToPose goal of
its own server, as bt_navigator does.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from apfnav.common.codec import (
    CANCEL_RESPONSE,
    GOAL_RESPONSE,
    NAVIGATION_FEEDBACK,
    NAVIGATION_GOAL,
    NAVIGATION_RESULT,
    InvalidMessageError,
    encode,
)
from apfnav.common.keys import NavigateKeys
from apfnav.common.messages import CancelGoal, NavigationFeedback, NavigationResult
from apfnav.common.service import ServiceShell
from apfnav.services.ros2_bridge import actions, mapping
from apfnav.services.ros2_bridge.actions import ActionGoals

if TYPE_CHECKING:  # the service module builds these servers
    from apfnav.services.ros2_bridge.service import RosNode, ServiceReply

#: How long a goal or cancel waits for the navigator's answer (wall s) before it is refused.
NAVIGATOR_TIMEOUT_S = 2.0
#: Frames a goal may be given in: the world frame, as RViz (``map``) and the mirror (``odom``) name it.
WORLD_FRAMES = frozenset({"", "map", "odom"})


class ActionServer:
    """One Nav2 action server for the navigator of ``shell``'s namespace (see the module)."""

    def __init__(self, shell: ServiceShell, node: RosNode, name: str, action_type: str, pool: ThreadPoolExecutor):
        actions.register_action_types()
        self.shell = shell
        self.name = name
        self.action_type = action_type
        self.keys = NavigateKeys(shell.keys.namespace)
        self.goals = ActionGoals()
        self._pool = pool
        self._lock = threading.Lock()
        self._held: dict[bytes, list[ServiceReply]] = {}  # get_result queries waiting for the goal's end
        entities = actions.action_entities(action_type)
        self._feedback = node.publisher(f"{name}/{entities['feedback'].suffix}", entities["feedback"].ros_type)
        status = entities["status"]
        self._status = node.publisher(f"{name}/{status.suffix}", status.ros_type, status.qos, transient_local=True)
        for part, handler in (
            ("send_goal", self._on_send_goal),
            ("cancel_goal", self._on_cancel_goal),
            ("get_result", self._on_get_result),
        ):
            node.service_server(f"{name}/{entities[part].suffix}", entities[part], self._offload(handler))
        shell.subscribe(self.keys.feedback, NAVIGATION_FEEDBACK, self.on_feedback)
        shell.subscribe(self.keys.result, NAVIGATION_RESULT, self.on_result)
        self.publish_status()

    def _offload(self, handler: Any) -> Any:
        """Requests are answered on the pool: asking the navigator blocks, and a Zenoh callback must not."""

        def offloaded(message: Any, reply: ServiceReply) -> None:
            self._pool.submit(self.shell.guarded, self.name, lambda m: handler(m, reply), message)

        return offloaded

    # -- the three services ------------------------------------------------------------------
    def _on_send_goal(self, request: Any, reply: ServiceReply) -> None:
        uuid = actions.uuid_of(request.goal_id)
        accepted_ns = self.submit(uuid, request.goal)
        response = actions.typestore().types[f"{self.action_type}_SendGoal_Response"]
        reply(response(accepted=accepted_ns is not None, stamp=mapping.ros_time_ns(accepted_ns or 0)))
        if accepted_ns is not None:
            self.publish_status()

    def submit(self, uuid: bytes, goal: Any) -> int | None:
        """Ask the navigator to drive to ``goal`` (a Nav2 goal message) under ``uuid``: the accept stamp
        (ns), or None when it is refused (the reason is logged)."""
        with self._lock:
            known = uuid in self.goals.goals
        reason = "a goal with this id was already sent" if known else self._frame_problem(goal)
        if reason is None:
            try:  # encoded once, and checked by the navigator's own codec (NaN, bounds) before it goes
                payload = encode(actions.navigation_goal(self.action_type, goal, uuid))
                NAVIGATION_GOAL.decode(payload)
            except (InvalidMessageError, ValueError, IndexError) as exc:
                reason = f"not a valid goal: {exc}"
            else:
                reason = self._ask_navigator(payload)
        if reason is not None:
            self.shell.log.warning("%s: goal %s rejected: %s", self.name, uuid.hex(), reason)
            return None
        accepted_ns = time.time_ns()
        with self._lock:
            self.goals.accept(uuid, accepted_ns)
        self.shell.log.info("%s: goal %s accepted", self.name, uuid.hex())
        return accepted_ns

    def _frame_problem(self, goal: Any) -> str | None:
        poses = [goal.pose] if hasattr(goal, "pose") else list(goal.poses)
        frames = {p.header.frame_id for p in poses} - WORLD_FRAMES
        return f"frame {sorted(frames)[0]!r}: goals are taken in map (= odom)" if frames else None

    def _ask_navigator(self, goal: bytes) -> str | None:
        """None when the navigator accepted the encoded goal, else why not."""
        for payload in self.shell.transport.query(self.keys.goal, NAVIGATOR_TIMEOUT_S, goal):
            try:
                response = GOAL_RESPONSE.decode(payload)
            except InvalidMessageError:
                continue
            return None if response.accepted else response.reason or "the navigator refused it"
        return f"no navigator answered on {self.keys.goal}"

    def _on_cancel_goal(self, request: Any, reply: ServiceReply) -> None:
        info = request.goal_info
        stamp_ns = int(info.stamp.sec) * 1_000_000_000 + int(info.stamp.nanosec)
        with self._lock:
            code, chosen = self.goals.cancel(actions.uuid_of(info.goal_id), stamp_ns)
        if chosen:
            self.publish_status()  # CANCELING, before the response (rcl_action)
        reply(actions.cancel_response(code, chosen))
        for goal in chosen:
            self._cancel_at_navigator(goal.uuid)

    def _cancel_at_navigator(self, uuid: bytes) -> None:
        cancel = CancelGoal(goal_id=actions.goal_id_of(uuid))
        for payload in self.shell.transport.query(self.keys.cancel, NAVIGATOR_TIMEOUT_S, encode(cancel)):
            try:
                response = CANCEL_RESPONSE.decode(payload)
            except InvalidMessageError:
                continue
            if response.canceled:
                return  # its result (canceled) ends the goal here
            break
        # The navigator had it no longer (it ended meanwhile: its result ends the goal) or is gone.
        self.shell.log.warning("%s: the navigator did not cancel goal %s", self.name, uuid.hex())

    def _on_get_result(self, request: Any, reply: ServiceReply) -> None:
        uuid = actions.uuid_of(request.goal_id)
        with self._lock:
            goal = self.goals.goals.get(uuid)
            if goal is not None and goal.result is None:
                self._held.setdefault(uuid, []).append(reply)
                return
        status = goal.status if goal is not None else actions.UNKNOWN
        reply(actions.result_response(self.action_type, status, goal.result if goal is not None else None))

    # -- what the navigator says -----------------------------------------------------------------
    def on_feedback(self, feedback: NavigationFeedback) -> None:
        uuid = bytes.fromhex(feedback.goal_id)
        with self._lock:
            goal = self.goals.goals.get(uuid)
            if goal is None or goal.status != actions.EXECUTING:
                return
        message = actions.feedback_message(self.action_type, uuid, feedback, "odom")
        self._feedback(message, time.time())

    def on_result(self, result: NavigationResult) -> None:
        uuid = bytes.fromhex(result.goal_id)
        with self._lock:
            goal = self.goals.finish(uuid, result, time.monotonic())
            if goal is None:
                return
            held = self._held.pop(uuid, [])
            self.goals.expire(time.monotonic())
        response = actions.result_response(self.action_type, goal.status, result)
        for reply in held:  # the held results first, then the status (rclcpp_action's order)
            reply(response)
        self.publish_status()
        self.shell.log.info("%s: goal %s ended %s", self.name, uuid.hex(), result.state)

    def publish_status(self) -> None:
        with self._lock:
            message = actions.status_array(self.goals)
        self._status(message, time.time())


class GoalPoseListener:
    """RViz's "2D Goal Pose": each PoseStamped on ``goal_pose`` is a new NavigateToPose goal."""

    def __init__(self, node: RosNode, server: ActionServer, pool: ThreadPoolExecutor) -> None:
        self.server = server
        self._pool = pool
        node.subscription("goal_pose", mapping.POSE_STAMPED, self.on_pose, "::,5:,:,:,,")

    def on_pose(self, pose: Any) -> None:
        goal = actions.typestore().types[f"{self.server.action_type}_Goal"](pose=pose, behavior_tree="")
        self._pool.submit(self._submit, goal)

    def _submit(self, goal: Any) -> None:
        if self.server.submit(os.urandom(16), goal) is not None:
            self.server._publish_status()


def serve_navigation(shell: ServiceShell, node: RosNode) -> list[ActionServer]:
    """The three action servers and the ``goal_pose`` subscription of one robot's node."""
    pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="ros2-action")
    servers = [ActionServer(shell, node, name, kind, pool) for name, kind in actions.NAVIGATION_ACTIONS.items()]
    GoalPoseListener(node, servers[0], pool)
    return servers
