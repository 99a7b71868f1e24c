"""The wire contract: every message apfnav puts on Zenoh.

Each message is a tagged msgspec Struct encoded as MessagePack (a map, so a
subscriber in another language can read it by field name). The tag (field
``type``) makes a Twist put on ``robot/odom`` a validation error instead of a
misread Odometry. Numbers carry bounds, so NaN, infinity and absurd values are
rejected by the decoder itself. Schema evolution follows msgspec's rules: new
fields are added with defaults, a field's type never changes, so an older
service ignores what it does not know and a newer one fills in defaults.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

# Bounds are generous physical limits; their job is to reject NaN/inf (which
# fail every comparison) and garbage, not to enforce robot limits.
Stamp = Annotated[float, msgspec.Meta(ge=0.0, le=1e9, description="sim time, s")]
Metres = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
PositiveMetres = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e12)]
Radians = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
Speed = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3, description="m/s or rad/s")]
Force = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12, description="N")]
Count = Annotated[int, msgspec.Meta(ge=0)]
ShortText = Annotated[str, msgspec.Meta(max_length=512)]
ServiceName = Annotated[str, msgspec.Meta(pattern=r"^[a-z][a-z0-9_]{0,31}$")]
#: A goal's id: a UUID's 16 bytes in hex, as action_msgs/GoalInfo carries it.
GoalId = Annotated[str, msgspec.Meta(pattern=r"^[0-9a-f]{32}$")]


class Odometry(msgspec.Struct, tag=True, frozen=True):
    """Robot pose and velocity at sim time ``stamp`` (published by the sim)."""

    stamp: Stamp
    x: Metres
    y: Metres
    theta: Radians
    v: Speed = 0.0
    omega: Speed = 0.0


class DesiredPose(msgspec.Struct, tag=True, frozen=True):
    """The APF's target one control period ahead, answering the odometry at ``stamp``.

    The forces are carried for display and monitoring only.
    """

    stamp: Stamp
    x: Metres
    y: Metres
    theta: Radians
    f_att_x: Force = 0.0
    f_att_y: Force = 0.0
    f_rep_x: Force = 0.0
    f_rep_y: Force = 0.0
    f_x: Force = 0.0
    f_y: Force = 0.0
    goal_distance_m: NonNegative = 0.0
    stalled: bool = False
    #: The default profile's route: ``direct`` (pulled by the goal), ``route`` (by the sub-goal below) or
    #: ``unreachable`` (no route, or the goal inside an obstacle: ``detail`` says which); bumped version: a new route.
    route_mode: Literal["", "direct", "route", "unreachable"] = ""
    route_version: Count = 0
    subgoal_x: Metres | None = None
    subgoal_y: Metres | None = None
    unreachable: bool = False
    detail: ShortText = ""


#: ``holding``: the controller stops the robot because its planner is gone (or the
#: collision monitor vetoed the motion, with the reason in its status).
#: ``stopping``: no goal is being driven (it ended, or was canceled): the robot is brought to rest.
TwistState = Literal["tracking", "goal_reached", "stalled", "unreachable", "waiting", "holding", "stopping"]
#: Command states that mean the graph is not whole yet (:attr:`Twist.answers`).
NOT_AN_ANSWER = frozenset({"holding", "waiting"})


class Twist(msgspec.Struct, tag=True, frozen=True):
    """Velocity command answering the odometry at ``stamp`` (published by the controller).

    ``d``, ``alpha``, ``psi`` and ``lyapunov_v`` are the controller's error state
    and Lyapunov value at this step, so stability can be monitored.
    """

    stamp: Stamp
    v: Speed
    omega: Speed
    d: NonNegative = 0.0
    alpha: Radians = 0.0
    psi: Radians = 0.0
    lyapunov_v: NonNegative = 0.0
    state: TwistState = "tracking"
    #: The collision monitor zeroed v: something closer than the stop distance lies ahead.
    safety_stop: bool = False
    #: Why the robot stopped for good (state ``unreachable``: the planner's reason), or (``tracking``)
    #: why it was slowed (an answer late behind the odometry: (M2)).
    detail: ShortText = ""

    @property
    def answers(self) -> bool:
        """Whether this command comes from a whole graph: ``holding`` (no planner) and ``waiting``
        (no goal) do not. In lockstep, sim time and the navigator's decisions stand still until one does."""
        return self.state not in NOT_AN_ANSWER


#: What a target says of its goal: ``executing`` (drive there), ``idle`` (no goal yet: wait), or how the
#: goal ended (hold still: the controller brings the robot to rest).
TargetStatus = Literal["idle", "executing", "succeeded", "canceled", "aborted"]
#: The odometry stamp a target was decided at; -1: before the first odometry of an episode.
DecisionStamp = Annotated[float, msgspec.Meta(ge=-1.0, le=1e9)]


class Goal(msgspec.Struct, tag=True, frozen=True):
    """Where to drive now: the navigator's target on ``<ns>/goal`` (docs/contract/navigation.md).

    ``theta`` is an optional final heading. ``goal_id`` and ``waypoint`` (of ``waypoints``, loops
    counted) name the navigation goal and the waypoint it serves; ``status`` says whether to drive
    (``executing``), wait for a goal
    (``idle``) or hold still because the goal ended (``reason`` says why). ``decided_s`` is the
    odometry stamp the navigator decided it at: the target is in force for later odometry. With
    ``lockstep`` the navigator answers every step, and the planner, the controller and the sim pair
    odometry k with the target decided at odometry k − 1 (:class:`apfnav.common.episode.TargetPairing`).
    """

    x: Metres
    y: Metres
    theta: Radians | None = None
    tolerance_m: PositiveMetres = 0.05
    goal_id: GoalId | None = None
    waypoint: Count = 0
    waypoints: Count = 1
    status: TargetStatus = "executing"
    reason: ShortText = ""
    decided_s: DecisionStamp = -1.0
    lockstep: bool = False

    @property
    def last(self) -> bool:
        """Whether it is its goal's last point."""
        return self.waypoint + 1 >= self.waypoints

    def plain(self) -> Goal:
        """The target without when and how it was decided (what the cores compare)."""
        return msgspec.structs.replace(self, decided_s=-1.0, lockstep=False)

    @property
    def drives(self) -> bool:
        """Whether the robot is to drive to it (else it holds still)."""
        return self.status == "executing"


class Workspace(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Axis-aligned workspace bounds, metres."""

    x_min: Metres
    x_max: Metres
    y_min: Metres
    y_max: Metres

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("workspace needs x_min < x_max and y_min < y_max")


class ObstacleMap(msgspec.Struct, tag=True, frozen=True):
    """Static circles and walls (segments) as parallel arrays (compact for 10^5 circles), plus the bounds.

    The walls were added with defaults, so an older reader still decodes the map (and ignores them).
    Moving obstacles are never listed: only the lidar sees them.
    """

    workspace: Workspace
    xs: list[Metres] = []
    ys: list[Metres] = []
    radii: list[PositiveMetres] = []
    wall_x1: list[Metres] = []
    wall_y1: list[Metres] = []
    wall_x2: list[Metres] = []
    wall_y2: list[Metres] = []

    def __post_init__(self) -> None:
        if not (len(self.xs) == len(self.ys) == len(self.radii)):
            raise ValueError("obstacle arrays xs, ys, radii differ in length")
        if not (len(self.wall_x1) == len(self.wall_y1) == len(self.wall_x2) == len(self.wall_y2)):
            raise ValueError("wall arrays wall_x1, wall_y1, wall_x2, wall_y2 differ in length")


class RoutePlan(msgspec.Struct, tag=True, frozen=True):
    """The planner's global route (default profile), put on ``<ns>/route`` whenever it changes.

    ``mode``: ``direct`` (no route: the field pulls at the goal), ``route`` (the points, start to goal,
    are followed by sub-goals) or ``unreachable`` (``detail`` says why). ``bottleneck_m``: the
    clearance beyond the body at the route's narrowest point, what the free space allows.
    """

    stamp: Stamp
    version: Count
    mode: Literal["direct", "route", "unreachable"]
    xs: Annotated[list[Metres], msgspec.Meta(max_length=1_000_000)] = []
    ys: Annotated[list[Metres], msgspec.Meta(max_length=1_000_000)] = []
    length_m: NonNegative = 0.0
    bottleneck_m: Metres | None = None
    detail: ShortText = ""

    def __post_init__(self) -> None:
        if len(self.xs) != len(self.ys):
            raise ValueError("route arrays xs and ys differ in length")


Covariance = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]


class TrackedMover(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One tracked mover of :class:`Tracks`: (T1)'s state at the message's stamp, its disc's radius (T0), and
    the state's 4 × 4 covariance over (x, y, vx, vy), row-major (as ROS's covariance arrays)."""

    id: Count
    x: Metres
    y: Metres
    vx: Speed
    vy: Speed
    radius: NonNegative
    covariance: Annotated[list[Covariance], msgspec.Meta(min_length=16, max_length=16)]


class Tracks(msgspec.Struct, tag=True, frozen=True):
    """The planner's confirmed movers after the scan of ``stamp`` ((T0)–(T4)), put on ``<ns>/tracks`` with
    every scan it takes (an empty list: nothing moving in range)."""

    stamp: Stamp
    tracks: Annotated[list[TrackedMover], msgspec.Meta(max_length=10_000)] = []


class LaserScan(msgspec.Struct, tag=True, frozen=True):
    """One lidar sweep (``robot/scan``, docs/contract/keys-and-messages.md), taken at the pose of ``stamp``.

    ``ranges_m[k]`` is the range of the beam at angle_min + k·increment (sensor frame,
    counter-clockwise from the heading), from the sensor ``offset_x_m`` ahead of the body's
    centre (negative: behind it). REP 117: +inf is no return within range, −inf a return nearer
    than range_min; NaN and negative ranges are refused. ``angle_max_rad`` (as in ROS's
    LaserScan) makes the beam count checkable: it must be (angle_max − angle_min)/increment + 1.
    """

    stamp: Stamp
    angle_min_rad: Radians
    angle_max_rad: Radians
    angle_increment_rad: Annotated[float, msgspec.Meta(gt=0.0, le=7.0)]
    range_min_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e4)]
    range_max_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)]
    ranges_m: Annotated[list[float], msgspec.Meta(min_length=1, max_length=100_000)]
    offset_x_m: Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)] = 0.0

    def __post_init__(self) -> None:
        span = self.angle_max_rad - self.angle_min_rad
        expected = span / self.angle_increment_rad + 1.0
        if span < 0.0 or abs(expected - len(self.ranges_m)) > 1e-3 * max(1.0, expected):
            raise ValueError(
                f"{len(self.ranges_m)} ranges for angles {self.angle_min_rad}..{self.angle_max_rad} "
                f"every {self.angle_increment_rad} rad (expected {expected:.3f})"
            )
        if self.range_min_m >= self.range_max_m:
            raise ValueError("range_min_m must be below range_max_m")
        ranges = np.asarray(self.ranges_m)
        finite = np.isfinite(ranges)
        if np.isnan(ranges).any() or (ranges[finite] < 0.0).any() or (ranges[finite] > 1e6).any():
            raise ValueError("ranges must be 0..1e6 m, +inf (no return) or -inf (too near); NaN is never sent")


ServiceState = Literal[
    "starting", "waiting", "running", "holding", "stalled", "unreachable", "stopped", "finished", "error"
]


class LatencyPercentiles(msgspec.Struct, frozen=True):
    p50: float
    p99: float
    max: float


class ErrorPercentiles(msgspec.Struct, frozen=True):
    """p50, p95 and max of an error over a run, m."""

    p50: float
    p95: float
    max: float


class Status(msgspec.Struct, tag=True, frozen=True):
    """A service's health, published at 1 Hz and on change on ``<ns>/status/<service>``.

    ``handler_us``: how long the service takes to answer, from a sample's arrival in its callback to
    the put of the answer it causes (the recent answers; None before the first).
    """

    service: ServiceName
    state: ServiceState
    received: Count = 0
    rejected: Count = 0
    published: Count = 0
    last_error: ShortText = ""
    last_stamp: Stamp = 0.0
    detail: ShortText = ""
    handler_us: LatencyPercentiles | None = None


Outcome = Literal["reached", "stalled", "unreachable", "collision", "timeout", "error", "canceled"]


class RunSummary(msgspec.Struct, tag=True, frozen=True):
    """The end-of-run record of docs/contract/summary.md, published by the sim on ``<ns>/run/summary``."""

    scenario: str
    outcome: Outcome
    time_to_goal_s: float | None
    sim_time_s: float
    path_length_m: float
    min_clearance_m: float | None
    final_position_error_m: float
    final_heading_rad: float
    final_x: float
    final_y: float
    collisions: int
    stalls: int
    steps: int
    wall_time_s: float
    steps_per_s: float
    loop_latency_us: LatencyPercentiles | None
    clock: Literal["realtime", "lockstep"] = "realtime"
    speed: float = 1.0
    lockstep_timeouts: int = 0
    overruns: int = 0
    dwell_time_s: float = 0.0
    mean_abs_accel_mps2: float = 0.0
    pacing_lateness_us: LatencyPercentiles | None = None
    detail: str = ""
    #: Times the robot stopped to turn on the spot away from the goal: |v| < 0.05 m/s with |ω| > 1 rad/s
    #: while more than 0.3 m from the goal (each entry into that state counts once).
    stop_turn_events: int = 0
    #: Mean |Δω|/Δt over the run, rad/s² (MRPB's angular smoothness; mean_abs_accel_mps2 is the linear one).
    mean_abs_angular_accel_rad_s2: float = 0.0
    #: Path length / straight line from start to goal (None when the run did not reach the goal).
    path_ratio: float | None = None
    #: A fleet's run (docs/contract/scenarios.md, "Fleets"): each robot's own summary, by name (None: one robot) ...
    robots: dict[str, RunSummary] | None = None
    #: ... and the body-to-body contacts between its robots, each touching pair once.
    robot_collisions: int | None = None
    #: The last goal's waypoints (docs/contract/navigation.md): when each was reached, how close (None: not).
    waypoints: list[WaypointResult] | None = None
    #: Every goal driven to in the run, in order (a preempted or canceled one too).
    goals: list[GoalSummary] | None = None
    #: Steps on which the body entered a keep-out zone (each entry counts once).
    keepout_violations: int = 0
    #: The highest speed while the body centre was inside each speed zone, m/s (0: never inside).
    max_speed_in_zones_mps: list[float] | None = None
    #: Contacts a mover began with the robot at rest or moving away from it (each counted once): not the
    #: robot's doing, so they are not ``collisions`` and do not end the run.
    struck: int = 0
    #: With ``[odometry]`` error: how far the pose the robot was given (its odometry) lay from the truth,
    #: over every step (None: perfect odometry).
    localization_error_m: ErrorPercentiles | None = None


def summary_to_builtins(summary: RunSummary) -> dict:
    """The summary as plain JSON-ready data, without the wire tag."""
    data = msgspec.to_builtins(summary)
    data.pop("type", None)
    return data


def summary_to_json(summary: RunSummary, indent: int | None = None) -> str:
    """docs/contract/summary.md's JSON object (no wire tag)."""
    return json.dumps(summary_to_builtins(summary), indent=indent)


def summary_from_json(text: str | bytes) -> RunSummary:
    """A summary JSON object (as written by :func:`summary_to_json`), validated into the Struct."""
    return msgspec.json.decode(text, type=RunSummary)


def write_summary(path: Path, summary: RunSummary) -> None:
    """Write the summary JSON to ``path`` atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(summary_to_json(summary, indent=2) + "\n")
    tmp.replace(path)


# -- navigation: a goal's life in the shape of a ROS 2 action (action_msgs) ---------------------------
#: A goal's state, action_msgs/msg/GoalStatus by name (:data:`GOAL_STATUS`: the numbers ROS gives them).
GoalState = Literal["accepted", "executing", "canceling", "succeeded", "canceled", "aborted"]
GOAL_STATUS: dict[str, int] = {
    "accepted": 1,
    "executing": 2,
    "canceling": 3,
    "succeeded": 4,
    "canceled": 5,
    "aborted": 6,
}
#: The states a goal ends in: its result is final.
TERMINAL_STATES: frozenset[str] = frozenset({"succeeded", "canceled", "aborted"})
#: ``stop``: halt (and dwell) at every waypoint, Nav2's FollowWaypoints; ``through``: pass through
#: them and halt at the last, NavigateThroughPoses.
MissionMode = Literal["stop", "through"]


class Waypoint(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One pose of a goal: where, the heading to reach there (``stop`` mode), how long to wait there."""

    x: Metres
    y: Metres
    theta: Radians | None = None
    wait_s: Annotated[float, msgspec.Meta(ge=0.0, le=86_400.0)] = 0.0
    tolerance_m: PositiveMetres = 0.05


class NavigationGoal(msgspec.Struct, tag=True, frozen=True):
    """A goal for the navigator (query ``<ns>/navigate/goal``): one pose, or waypoints driven in order,
    ``loops`` times."""

    goal_id: GoalId
    waypoints: Annotated[list[Waypoint], msgspec.Meta(min_length=1, max_length=10_000)]
    mode: MissionMode = "stop"
    loops: Annotated[int, msgspec.Meta(ge=1, le=1_000)] = 1


class GoalResponse(msgspec.Struct, tag=True, frozen=True):
    """The navigator's answer to a goal: accepted (it preempts the active one), or rejected with why."""

    goal_id: GoalId
    accepted: bool
    reason: ShortText = ""
    stamp: Stamp = 0.0


class CancelGoal(msgspec.Struct, tag=True, frozen=True):
    """Cancel a goal (query ``<ns>/navigate/cancel``); no id: whatever goal is active."""

    goal_id: GoalId | None = None


class CancelResponse(msgspec.Struct, tag=True, frozen=True):
    """The goals a cancel ended (none: there was no such active goal, ``reason`` says so)."""

    canceled: Annotated[list[GoalId], msgspec.Meta(max_length=16)] = []
    reason: ShortText = ""


class NavigationFeedback(msgspec.Struct, tag=True, frozen=True):
    """How the active goal goes (``<ns>/navigate/feedback``, at least 2 Hz of sim time): Nav2's
    NavigateToPose feedback, with the waypoint being driven to."""

    goal_id: GoalId
    stamp: Stamp
    x: Metres
    y: Metres
    theta: Radians
    waypoint: Count
    waypoints: Count
    distance_remaining_m: NonNegative
    navigation_time_s: NonNegative
    estimated_time_remaining_s: NonNegative | None = None
    recoveries: Count = 0


class WaypointResult(msgspec.Struct, frozen=True):
    """When a waypoint was reached (sim time) and how far from it the robot was then (None: not reached)."""

    reached_at_s: Stamp | None = None
    error_m: NonNegative | None = None


class NavigationResult(msgspec.Struct, tag=True, frozen=True):
    """How a goal ended (``<ns>/navigate/result``, also answered as a query): ``succeeded``, ``canceled``
    or ``aborted`` with the reason, and each waypoint's time and error."""

    goal_id: GoalId
    state: GoalState
    stamp: Stamp
    navigation_time_s: NonNegative
    reason: ShortText = ""
    waypoints: Annotated[list[WaypointResult], msgspec.Meta(max_length=10_000)] = []


class GoalSummary(msgspec.Struct, frozen=True):
    """One goal driven to in a run, measured by the sim from its ground truth (docs/contract/summary.md).

    ``time_to_goal_s``: sim time first within the tolerance of its last point while that point was the
    target; ``path_ratio``: path length while it was driven / the straight legs from the pose where it
    began through its waypoints (None unless it succeeded)."""

    goal_id: GoalId | None
    state: TargetStatus
    began_at_s: float
    ended_at_s: float | None = None
    reason: str = ""
    time_to_goal_s: float | None = None
    final_position_error_m: float = 0.0
    path_length_m: float = 0.0
    path_ratio: float | None = None
    waypoints: list[WaypointResult] = []
