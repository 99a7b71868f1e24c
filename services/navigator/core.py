"""The navigator's core: the one owner of a goal's life, in the shape of a ROS 2 action (no I/O).

A goal (:class:`NavigationGoal`: waypoints, a mode, loops) is accepted or rejected with the reason
(:class:`GoalCheck`); one goal is active at a time and a new one preempts it (the old one ends
``canceled``); a cancel ends it ``canceled`` and leaves the robot without a target, so the controller
stops it. While a goal runs the navigator says where to drive now (:attr:`Navigator.target`, the
pose the planner and the controller are given), sends feedback at least every
:data:`FEEDBACK_PERIOD_S` of sim time, and ends the goal:

- ``succeeded`` once the last waypoint (of the last loop) is reached: the controller reports the
  robot at rest within the waypoint's tolerance (``goal_reached``) and the odometry agrees — the
  odometry check, and a command's stamp later than the target's, keep a command still answering
  the previous waypoint from counting;
- a ``stop`` waypoint is reached the same way, then held for its ``wait_s`` (the last one's wait is
  not held: reaching it ends the goal); a ``through``
  waypoint is passed once the body comes within :data:`PASS_RADIUS_M` of it (or its tolerance,
  whichever is larger), without stopping;
- ``aborted`` when the controller reports ``stalled`` or ``unreachable`` for the current target (its
  detail is the reason),
  or when the planner or the controller has been gone for :data:`MEMBER_TIMEOUT_S` of sim time (a
  shorter absence is counted as a recovery: the controller holds the robot meanwhile);
- ``aborted`` by :meth:`Navigator.end_episode` when the world ends first (a collision, the time
  limit).

The states are action_msgs's (:data:`GOAL_STATUS`). Times are sim time, from the odometry stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from apfnav.common.geometry import clip
from apfnav.common.messages import (
    CancelGoal,
    CancelResponse,
    Goal,
    GoalResponse,
    NavigationFeedback,
    NavigationGoal,
    NavigationResult,
    ObstacleMap,
    Odometry,
    RoutePlan,
    Twist,
    Waypoint,
    WaypointResult,
    Workspace,
)
from apfnav.common.obstacles import Obstacles
from apfnav.common.scenario import World
from apfnav.common.zones import Zones

#: Feedback at least this often (sim time): 5 Hz, above the 2 Hz a client may rely on.
FEEDBACK_PERIOD_S = 0.2
#: A ``through`` waypoint counts as passed once the body centre is this close (or within its tolerance).
PASS_RADIUS_M = 0.3
#: The planner or the controller gone this long (sim time) aborts the goal.
MEMBER_TIMEOUT_S = 10.0
#: The speed an estimate assumes before the robot has shown its own (the Waffle Pi's limit, m/s).
NOMINAL_SPEED_MPS = 0.26
#: The ids of ended goals the navigator remembers, so a reused id is refused.
REMEMBERED_IDS = 1024
#: The most points a goal may drive to, waypoints times loops (a result lists each).
MAX_POINTS = 10_000
#: A result's reason is ShortText.
SHORT_TEXT = 512


@dataclass(frozen=True)
class GoalCheck:
    """Whether a goal can be driven to: every waypoint's body fits in the workspace and overlaps no
    mapped obstacle (:meth:`Obstacles.overlap_at`) or keep-out zone. NaN and absurd numbers never get here (the
    decoder refuses them)."""

    workspace: Workspace
    obstacles: Obstacles
    zones: Zones = Zones()

    @classmethod
    def of_map(cls, obstacle_map: ObstacleMap, body_radius_m: float, zones: Zones | None = None) -> GoalCheck:
        return cls(obstacle_map.workspace, Obstacles.of_map(obstacle_map, body_radius_m), zones or Zones())

    @classmethod
    def of_scenario(cls, world: World) -> GoalCheck:
        """The scenario's workspace, mapped obstacles and keep-out zones."""
        return cls.of_map(world.obstacle_map(), world.robot_radius, Zones.of(world))

    def refusal(self, goal: NavigationGoal) -> str:
        """Why ``goal`` cannot be driven to ('' when it can)."""
        if len(goal.waypoints) * goal.loops > MAX_POINTS:
            return f"{len(goal.waypoints)} waypoints x {goal.loops} loops is over {MAX_POINTS} points to drive to"
        r = self.obstacles.body_radius_m
        ws = self.workspace
        for i, point in enumerate(goal.waypoints):
            where = (
                f"({point.x:g}, {point.y:g})"
                if len(goal.waypoints) == 1
                else f"waypoint {i} ({point.x:g}, {point.y:g})"
            )

            if not (ws.x_min + r <= point.x <= ws.x_max - r and ws.y_min + r <= point.y <= ws.y_max - r):
                return (
                    f"{where} is outside the workspace x {ws.x_min:g}..{ws.x_max:g}, y {ws.y_min:g}..{ws.y_max:g} "
                    f"(the body, radius {r:g} m, must fit)"
                )
            overlap = self.obstacles.overlap_at(point.x, point.y)
            if overlap > 0.0:
                return f"{where} is inside an obstacle (the body would overlap it by {overlap:.3f} m)"
            zone = self.zones.keepout_overlap(point.x, point.y, r)
            if zone is not None:
                return f"{where} is inside keep-out zone {zone} (the body must never enter it)"
        return ""


def leg_lengths(points: list[Waypoint]) -> np.ndarray:
    """Straight-line length of each leg between consecutive waypoints."""
    xy = np.array([[p.x, p.y] for p in points], dtype=float)
    return np.hypot(*np.diff(xy, axis=0).T) if len(points) > 1 else np.zeros(0)


def along_route(x: float, y: float, route: RoutePlan) -> float:
    """Distance left along a route from (x, y): to the nearest point of the polyline (a segment's foot),
    then along the polyline to its end."""
    xs, ys = np.asarray(route.xs, dtype=float), np.asarray(route.ys, dtype=float)
    dx, dy = np.diff(xs), np.diff(ys)
    lengths = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = clip(((x - xs[:-1]) * dx + (y - ys[:-1]) * dy) / lengths**2, 0.0, 1.0)
    u = np.nan_to_num(u)  # a zero-length segment: its start
    gaps = np.hypot(xs[:-1] + u * dx - x, ys[:-1] + u * dy - y)
    k = int(np.argmin(gaps))
    return float(gaps[k] + (1.0 - u[k]) * lengths[k] + np.sum(lengths[k + 1 :]))


@dataclass
class ActiveGoal:
    """The goal being driven: its waypoints over every loop, the one driven to, what happened so far."""

    goal: NavigationGoal
    accepted_at_s: float
    points: list[Waypoint]
    results: list[WaypointResult]
    index: int = 0
    dwell_until_s: float | None = None
    driven_m: float = 0.0
    recoveries: int = 0
    last_feedback_s: float = -math.inf
    route: RoutePlan | None = None
    #: The odometry stamp at which the current waypoint became the target: a command answering an
    #: odometry up to it still answers the previous target, and its verdict does not count.
    target_since_s: float = -math.inf
    #: From each waypoint on, once per goal (feedback reads them every 0.2 s): the legs' length to the
    #: last waypoint, and the dwells still to be held.
    legs_after_m: np.ndarray = field(default_factory=lambda: np.zeros(1))
    dwells_after_s: np.ndarray = field(default_factory=lambda: np.zeros(1))

    @classmethod
    def of(cls, goal: NavigationGoal, now_s: float) -> ActiveGoal:
        points = list(goal.waypoints) * goal.loops  # at most MAX_POINTS (GoalCheck refuses more)
        # Before the first odometry (now −1) the goal is in force from odometry 0 on.
        active = cls(goal, max(now_s, 0.0), points, [WaypointResult() for _ in points], target_since_s=now_s)
        legs = np.append(leg_lengths(points), 0.0)
        dwells = np.array([0.0 if active.passes(i) else p.wait_s for i, p in enumerate(points[:-1])] + [0.0])
        active.legs_after_m = np.cumsum(legs[::-1])[::-1]
        active.dwells_after_s = np.cumsum(dwells[::-1])[::-1]
        return active

    @property
    def point(self) -> Waypoint:
        return self.points[self.index]

    @property
    def last(self) -> bool:
        return self.index == len(self.points) - 1

    def passes(self, index: int) -> bool:
        """Whether waypoint ``index`` is passed through rather than stopped at (all but the last, ``through``)."""
        return self.goal.mode == "through" and index != len(self.points) - 1


@dataclass
class Update:
    """What one input changed: a new target (``target_changed``: then ``target``), feedback due, a goal's end."""

    target_changed: bool = False
    target: Goal | None = None
    feedback: NavigationFeedback | None = None
    result: NavigationResult | None = None


@dataclass
class Navigator:
    """Goals in, targets, feedback and results out (see the module docstring)."""

    #: None until there is a map to check goals against (every goal is refused meanwhile).
    check: GoalCheck | None
    active: ActiveGoal | None = None
    _ended_ids: list[str] = field(default_factory=list)
    _odom: Odometry | None = None
    _gone_since: dict[str, float] = field(default_factory=dict)
    #: The last goal ended: its point at the end, its result, the waypoint's index (the target says so).
    _last: tuple[Waypoint, NavigationResult, int] | None = None

    # -- goals and cancels -------------------------------------------------------------------
    def submit(self, goal: NavigationGoal, now_s: float) -> tuple[GoalResponse, Update]:
        """Accept ``goal`` (preempting the active one, which ends ``canceled``) or reject it with why.
        ``now_s``: the newest odometry's stamp (−1 before the first: the goal is in force from it)."""
        stamp = max(now_s, 0.0)
        if self.active is not None and self.active.goal == goal:  # asked again (a reply was lost): the same answer
            return GoalResponse(goal.goal_id, accepted=True, stamp=stamp), Update()
        reason = self._refusal(goal, now_s)
        if reason:
            return GoalResponse(goal.goal_id, accepted=False, reason=reason, stamp=stamp), Update()
        update = Update()
        if self.active is not None:
            update.result = self._end("canceled", f"preempted by goal {goal.goal_id}", now_s)
        self.active = ActiveGoal.of(goal, now_s)
        update.target_changed, update.target = True, self.target
        return GoalResponse(goal.goal_id, accepted=True, stamp=stamp), update

    def start(self, goal: NavigationGoal, now_s: float = -1.0) -> GoalResponse:
        """The scenario's own goal, at the start of an episode: submitted like any other, but refused it
        leaves nothing to drive, so it ends at once ``aborted`` as unreachable (the target says why)."""
        response, _ = self.submit(goal, now_s)
        if not response.accepted:
            point = goal.waypoints[-1]
            result = NavigationResult(
                goal.goal_id, "aborted", max(now_s, 0.0), 0.0, f"unreachable: {response.reason}"[:SHORT_TEXT]
            )
            self._last = (point, result, len(goal.waypoints) * goal.loops - 1)
        return response

    def _refusal(self, goal: NavigationGoal, now_s: float) -> str:
        if goal.goal_id in self._ended_ids or (self.active is not None and self.active.goal.goal_id == goal.goal_id):
            return f"goal id {goal.goal_id} was used before"
        gone = sorted(s for s, since in self._gone_since.items() if now_s - since >= MEMBER_TIMEOUT_S)
        if gone:
            return f"{', '.join(gone)} gone for {MEMBER_TIMEOUT_S:g} s or more: nobody to drive the robot"
        if self.check is None:
            return "no map yet: the sim's map has not come, so no goal can be checked"
        return self.check.refusal(goal)

    def cancel(self, request: CancelGoal, now_s: float) -> tuple[CancelResponse, Update]:
        """End the active goal ``canceled`` (if ``request`` names it, or names none); the robot is left
        without a target."""
        active = self.active
        if active is None or (request.goal_id is not None and request.goal_id != active.goal.goal_id):
            which = "no goal is active" if active is None else f"goal {request.goal_id} is not the active one"
            return CancelResponse(reason=which), Update()
        result = self._end("canceled", "canceled", now_s)
        return CancelResponse(canceled=[result.goal_id]), Update(target_changed=True, target=self.target, result=result)

    def end_episode(self, reason: str, now_s: float) -> Update:
        """The world ended first (a collision, the time limit): the active goal is aborted with ``reason``."""
        if self.active is None:
            return Update()
        result = self._end("aborted", reason, now_s)
        return Update(target_changed=True, target=self.target, result=result)

    @property
    def target(self) -> Goal:
        """The pose the planner and the controller drive to now: the active goal's current waypoint
        (``executing``), or, with none active, where the last goal ended and how (the robot holds
        still), or ``idle`` before any goal."""
        active = self.active
        if active is not None:
            point = active.point
            passing = active.passes(active.index)
            return Goal(
                x=point.x,
                y=point.y,
                theta=None if passing else point.theta,
                tolerance_m=point.tolerance_m,
                goal_id=active.goal.goal_id,
                waypoint=active.index,
                waypoints=len(active.points),
            )
        if self._last is not None:
            point, result, index = self._last
            return Goal(
                x=point.x,
                y=point.y,
                tolerance_m=point.tolerance_m,
                goal_id=result.goal_id,
                waypoint=index,
                waypoints=len(result.waypoints),
                status=result.state,  # type: ignore[arg-type]
                reason=result.reason,
            )
        odom = self._odom
        return Goal(x=odom.x if odom else 0.0, y=odom.y if odom else 0.0, status="idle")

    # -- what the graph reports ------------------------------------------------------------------
    def on_odom(self, odom: Odometry) -> Update:
        """Progress: distance driven, a ``through`` waypoint passed, a dwell over, a member gone too long;
        feedback when due."""
        previous, self._odom = self._odom, odom
        active = self.active
        if active is None:
            return Update()
        if previous is not None and odom.stamp > previous.stamp:
            active.driven_m += math.hypot(odom.x - previous.x, odom.y - previous.y)
        update = self._member_timeout(odom.stamp)
        if update is not None:
            return update
        update = Update()
        point = active.point
        if active.dwell_until_s is not None and odom.stamp >= active.dwell_until_s:
            update = self._advance(odom.stamp)
        elif active.dwell_until_s is None and active.passes(active.index):
            if math.hypot(odom.x - point.x, odom.y - point.y) <= max(PASS_RADIUS_M, point.tolerance_m):
                self._reached(odom)
                update = self._advance(odom.stamp)
        if self.active is not None and odom.stamp - self.active.last_feedback_s >= FEEDBACK_PERIOD_S - 1e-9:
            update.feedback = self.feedback(odom)
        return update

    def on_command(self, command: Twist) -> Update:
        """The controller's verdict on the current waypoint: reached (then dwell or go on), or given up."""
        active, odom = self.active, self._odom
        if active is None or odom is None or active.dwell_until_s is not None:
            return Update()
        if command.stamp <= active.target_since_s:  # it answers an odometry from before this target
            return Update()
        if command.state in ("stalled", "unreachable"):
            reason = f"{command.state}: {command.detail}" if command.detail else command.state
            result = self._end("aborted", reason, odom.stamp)
            return Update(target_changed=True, target=self.target, result=result)
        point = active.point
        at_point = math.hypot(odom.x - point.x, odom.y - point.y) <= point.tolerance_m + 1e-9
        if command.state != "goal_reached" or not at_point or active.passes(active.index):
            return Update()
        self._reached(odom)
        if point.wait_s > 0.0 and not active.last:
            active.dwell_until_s = odom.stamp + point.wait_s
            return Update()
        return self._advance(odom.stamp)

    def on_route(self, route: RoutePlan) -> None:
        """The planner's route to the current waypoint (feedback measures the distance left along it)."""
        if self.active is not None:
            self.active.route = route if route.mode == "route" and len(route.xs) >= 2 else None

    def on_stall(self) -> None:
        """The planner reported a stall it then worked round (a recovery, as Nav2 counts them)."""
        if self.active is not None:
            self.active.recoveries += 1

    def on_member(self, service: str, alive: bool, now_s: float) -> None:
        """A planner or controller's liveliness: gone now (counted as a recovery), or back."""
        if alive:
            self._gone_since.pop(service, None)
        elif service not in self._gone_since:
            self._gone_since[service] = now_s
            self.on_stall()

    # -- feedback and the end ----------------------------------------------------------------------
    def feedback(self, odom: Odometry) -> NavigationFeedback:
        """Where the active goal stands at ``odom``: distance left (along the route to the current
        waypoint, then leg by leg), navigation time, the time left at the speed shown so far."""
        active = self.active
        assert active is not None
        active.last_feedback_s = odom.stamp
        point = active.point
        straight = math.hypot(point.x - odom.x, point.y - odom.y)
        to_point = along_route(odom.x, odom.y, active.route) if active.route else straight
        remaining = to_point + float(active.legs_after_m[active.index])
        elapsed = max(0.0, odom.stamp - active.accepted_at_s)
        speed = active.driven_m / elapsed if elapsed >= 1.0 and active.driven_m > 0.05 else NOMINAL_SPEED_MPS
        return NavigationFeedback(
            goal_id=active.goal.goal_id,
            stamp=odom.stamp,
            x=odom.x,
            y=odom.y,
            theta=odom.theta,
            waypoint=active.index,
            waypoints=len(active.points),
            distance_remaining_m=remaining,
            navigation_time_s=elapsed,
            estimated_time_remaining_s=remaining / speed + float(active.dwells_after_s[active.index]),
            recoveries=active.recoveries,
        )

    def _reached(self, odom: Odometry) -> None:
        active = self.active
        assert active is not None
        point = active.point
        active.results[active.index] = WaypointResult(
            reached_at_s=odom.stamp, error_m=math.hypot(odom.x - point.x, odom.y - point.y)
        )

    def _advance(self, now_s: float) -> Update:
        """On to the next waypoint, or the goal's success after the last."""
        active = self.active
        assert active is not None
        active.dwell_until_s = None
        if active.last:
            result = self._end("succeeded", "", now_s)
            return Update(target_changed=True, target=self.target, result=result)
        active.index += 1
        active.target_since_s = now_s
        active.route = None  # the route to the previous waypoint says nothing about this one
        return Update(target_changed=True, target=self.target)

    def _member_timeout(self, now_s: float) -> Update | None:
        gone = [s for s, since in self._gone_since.items() if now_s - since >= MEMBER_TIMEOUT_S]
        if not gone:
            return None
        reason = f"{', '.join(sorted(gone))} gone for {MEMBER_TIMEOUT_S:g} s"
        result = self._end("aborted", reason, now_s)
        return Update(target_changed=True, target=self.target, result=result)

    def _end(self, state: str, reason: str, now_s: float) -> NavigationResult:
        active = self.active
        assert active is not None
        self.active = None
        self._ended_ids = [*self._ended_ids[-(REMEMBERED_IDS - 1) :], active.goal.goal_id]
        result = NavigationResult(
            goal_id=active.goal.goal_id,
            state=state,  # type: ignore[arg-type]
            stamp=max(now_s, 0.0),
            navigation_time_s=max(0.0, now_s - active.accepted_at_s),
            reason=reason[:SHORT_TEXT],
            waypoints=active.results,
        )
        self._last = (active.point, result, active.index)
        return result
