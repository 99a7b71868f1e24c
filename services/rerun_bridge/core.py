"""Messages → Rerun log calls: the bridge's pure core (no Zenoh, no sink, no clock).

Each ``on_*`` method takes one decoded message and returns the :class:`LogItem`
list to log, so the conversion is testable without a viewer. Entity paths are
a contract others rely on (README "Watching it in Rerun"):

- ``world/obstacles`` (circles, static), ``world/walls`` (segments, static), ``world/bounds`` (static),
  ``world/goal``, ``world/movers/<i>`` (each moving obstacle, when the bridge knows the scenario),
  ``world/scan`` (the lidar's returns in the world frame, coloured by range)
- ``world/robot`` (position with the body footprint as radius), ``world/robot/heading``,
  ``world/path`` (the trajectory so far), ``world/desired_pose``
- ``world/forces/attractive|repulsive|net`` (arrows at the robot)
- ``world/route`` (the planner's route, default profile; cleared when there is none), ``world/subgoal``
  (the sub-goal the field pulls at along it)
- ``plots/d``, ``plots/alpha``, ``plots/psi``, ``plots/lyapunov_V``, ``plots/v``, ``plots/omega``
- ``plots/quality/clearance`` (body to the map's nearest circle or wall, when the map is known),
  ``plots/quality/angular_accel`` (|Δω|/Δt), ``plots/quality/linear_accel`` (|Δv|/Δt),
  ``plots/quality/stop_turn`` (1 while stopped turning on the spot away from the goal)
- ``events`` (goal reached, stall, collision, services up/down, a goal's end)
- ``world/keepout/<i>``, ``world/speed_zones/<i>`` (the scenario's zones, static), ``world/waypoints``
  (the scenario's mission, static; ``world/goal`` is the one driven to now)
- ``plots/navigation/distance_remaining``, ``plots/navigation/time_remaining`` (the navigator's feedback)
- ``world/tracks`` (the planner's tracked movers, each a disc of its radius labelled with its id, default
  profile from the scan), ``world/tracks/velocity`` (where each will be in a second); cleared with none

:func:`blueprint` lays them out: the world large, the plots grouped beside it.

Times are sim seconds from the message stamps, on the ``sim_time`` timeline.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from apfnav.common.episode import StampOrder
from apfnav.common.messages import (
    DesiredPose,
    Goal,
    LaserScan,
    NavigationFeedback,
    ObstacleMap,
    Odometry,
    RoutePlan,
    RunSummary,
    Tracks,
    Twist,
)
from apfnav.common.obstacles import Obstacles
from apfnav.common.scan import scan_points
from apfnav.common.scenario import Scenario
from apfnav.common.stats import stop_turning
from apfnav.common.world import MoverPaths

TIMELINE = "sim_time"
#: Arrow length per newton of force, m/N (F_att is tens of newtons far from the goal).
FORCE_SCALE_M_PER_N = 0.01
#: The path is re-logged every this many odometry messages (5 Hz at 50 Hz odometry).
PATH_EVERY = 10

ROBOT_COLOR = (40, 120, 220)
OBSTACLE_COLOR = (200, 60, 60)
GOAL_COLOR = (40, 180, 80)
WALL_COLOR = (90, 90, 90)
KEEPOUT_COLOR = (220, 50, 50)
SPEED_ZONE_COLOR = (230, 160, 30)
MOVER_COLOR = (230, 140, 20)
ROUTE_COLOR = (150, 60, 200)
TRACK_COLOR = (20, 170, 170)


@dataclass(frozen=True)
class LogItem:
    entity_path: str
    archetype: object
    time_s: float | None = None  # None: static
    static: bool = False


def range_colors(ranges_m: np.ndarray, range_max_m: float) -> np.ndarray:
    """Near returns red, far ones blue (RGB, uint8)."""
    near = np.clip(1.0 - ranges_m / range_max_m, 0.0, 1.0)
    return np.stack([255 * near, 60 + 0 * near, 255 * (1.0 - near)], axis=1).astype(np.uint8)


class BridgeCore:
    """Converts the stack's messages to Rerun archetypes, keeping the path and de-duplicating commands.

    ``movers`` (from the scenario, when the bridge is given one) places the moving obstacles at
    each odometry's stamp; a scan is drawn once the odometry of its stamp (its pose) is known.
    """

    def __init__(self, robot_radius_m: float = 0.22, movers: MoverPaths | None = None) -> None:
        self.robot_radius_m = robot_radius_m
        self.movers = movers if movers is not None and movers.count else None
        self._poses: OrderedDict[float, Odometry] = OrderedDict()
        self._scans: OrderedDict[float, LaserScan] = OrderedDict()
        self._path: list[tuple[float, float]] = []
        self._last_pose: tuple[float, float, float] | None = None
        self._last_command_stamp = -1.0
        self._last_scan_stamp = -1.0  # the last scan logged (a re-sent one is not logged twice)
        self._odom_count = 0
        self._last_stamp = 0.0
        self._stamps = StampOrder()
        self._world: Obstacles | None = None
        self._goal: Goal | None = None
        self._previous: Odometry | None = None

    def on_obstacles(self, obstacle_map: ObstacleMap) -> list[LogItem]:
        self._world = Obstacles.of_map(obstacle_map, self.robot_radius_m)
        ws = obstacle_map.workspace
        corners = [(ws.x_min, ws.y_min), (ws.x_max, ws.y_min), (ws.x_max, ws.y_max), (ws.x_min, ws.y_max)]
        return [
            LogItem(
                "world/obstacles",
                rr.Points2D(
                    list(zip(obstacle_map.xs, obstacle_map.ys, strict=True)) or [[math.nan, math.nan]],
                    radii=list(obstacle_map.radii) or [0.0],
                    colors=[OBSTACLE_COLOR],
                ),
                static=True,
            ),
            LogItem("world/bounds", rr.LineStrips2D([[*corners, corners[0]]], radii=[0.01]), static=True),
            LogItem(
                "world/walls",
                rr.LineStrips2D(
                    [
                        [[x1, y1], [x2, y2]]
                        for x1, y1, x2, y2 in zip(
                            obstacle_map.wall_x1,
                            obstacle_map.wall_y1,
                            obstacle_map.wall_x2,
                            obstacle_map.wall_y2,
                            strict=True,
                        )
                    ],
                    radii=[0.03],
                    colors=[WALL_COLOR],
                ),
                static=True,
            ),
        ]

    def on_feedback(self, feedback: NavigationFeedback) -> list[LogItem]:
        """The navigator's feedback as two plots: distance and estimated time remaining."""
        t = feedback.stamp
        items = [LogItem("plots/navigation/distance_remaining", rr.Scalars([feedback.distance_remaining_m]), time_s=t)]
        if feedback.estimated_time_remaining_s is not None:
            remaining = rr.Scalars([feedback.estimated_time_remaining_s])
            items.append(LogItem("plots/navigation/time_remaining", remaining, time_s=t))
        return items

    def on_goal(self, goal: Goal) -> list[LogItem]:
        """The navigator's target, when it changes (in lockstep it is put every step): the point driven
        to, and an event; a goal that ended is an event alone."""
        target = goal.plain()
        if target == self._goal:
            return []
        self._goal = target
        if target.status == "idle":
            return []
        if not target.drives:
            why = f": {target.reason}" if target.reason else ""
            level = "INFO" if target.status == "succeeded" else "WARN"
            return [LogItem("events", rr.TextLog(f"goal {target.status}{why}", level=level), time_s=self._last_stamp)]
        of = f" (waypoint {target.waypoint + 1} of {target.waypoints})" if target.waypoints > 1 else ""
        label = f"goal ({goal.x:.2f}, {goal.y:.2f}){of}"
        return [
            LogItem(
                "world/goal",
                rr.Points2D([[goal.x, goal.y]], radii=[goal.tolerance_m], colors=[GOAL_COLOR], labels=[label]),
                time_s=self._last_stamp,
            ),
            LogItem("events", rr.TextLog(f"new {label}", level="INFO"), time_s=self._last_stamp),
        ]

    def on_odom(self, odom: Odometry) -> list[LogItem]:
        if self._stamps.observe(odom.stamp):
            self._path.clear()  # a new episode
            self._last_command_stamp = -1.0
            self._last_scan_stamp = -1.0
            self._previous = None
        self._last_stamp = odom.stamp
        self._last_pose = (odom.x, odom.y, odom.theta)
        if not self._path or self._path[-1] != (odom.x, odom.y):
            self._path.append((odom.x, odom.y))
        self._odom_count += 1
        heading = (math.cos(odom.theta) * self.robot_radius_m, math.sin(odom.theta) * self.robot_radius_m)
        items = [
            LogItem(
                "world/robot",
                rr.Points2D([[odom.x, odom.y]], radii=[self.robot_radius_m], colors=[ROBOT_COLOR]),
                time_s=odom.stamp,
            ),
            LogItem(
                "world/robot/heading", rr.Arrows2D(origins=[[odom.x, odom.y]], vectors=[heading]), time_s=odom.stamp
            ),
        ]
        if self._odom_count % PATH_EVERY == 1 or len(self._path) <= 2:
            items.append(LogItem("world/path", rr.LineStrips2D([self._path], radii=[0.01]), time_s=odom.stamp))
        if self.movers is not None:
            mx, my = self.movers.positions(odom.stamp)
            for i, (x, y, r) in enumerate(zip(mx, my, self.movers.radii, strict=True)):
                mover = rr.Points2D([[x, y]], radii=[r], colors=[MOVER_COLOR])
                items.append(LogItem(f"world/movers/{i}", mover, time_s=odom.stamp))
        self._poses[odom.stamp] = odom
        while len(self._poses) > 64:
            self._poses.popitem(last=False)
        scan = self._scans.pop(odom.stamp, None)
        items += self._quality_items(odom)
        return items + (self._scan_items(scan, odom) if scan is not None else [])

    def _quality_items(self, odom: Odometry) -> list[LogItem]:
        """The run summary's quality metrics as they evolve (docs/contract/summary.md, step by step)."""
        previous, self._previous = self._previous, odom
        values: dict[str, float] = {}
        if previous is not None and odom.stamp > previous.stamp:
            dt = odom.stamp - previous.stamp
            values["angular_accel"] = abs(odom.omega - previous.omega) / dt
            values["linear_accel"] = abs(odom.v - previous.v) / dt
        if self._goal is not None:
            distance = math.hypot(odom.x - self._goal.x, odom.y - self._goal.y)
            values["stop_turn"] = float(stop_turning(odom.v, odom.omega, distance))
        clearance = self._map_clearance(odom.x, odom.y)
        if clearance is not None:
            values["clearance"] = clearance
        return [LogItem(f"plots/quality/{name}", rr.Scalars([v]), time_s=odom.stamp) for name, v in values.items()]

    def _map_clearance(self, x: float, y: float) -> float | None:
        """The body's clearance to the map's nearest circle or wall, as the sim measures it (None: no map or empty)."""
        world = self._world
        if world is None:
            return None
        clearance = min(world.circle_clearance(x, y), world.wall_clearance(x, y))
        return clearance if math.isfinite(clearance) else None

    def on_route(self, plan: RoutePlan) -> list[LogItem]:
        """The planner's route (cleared without one); an unreachable goal is an event too."""
        t = plan.stamp
        if plan.xs:
            route = rr.LineStrips2D([list(zip(plan.xs, plan.ys, strict=True))], radii=[0.02], colors=[ROUTE_COLOR])
            items = [LogItem("world/route", route, time_s=t)]
        else:
            items = [LogItem("world/route", rr.Clear(recursive=False), time_s=t)]
        if plan.mode == "unreachable":
            items.append(LogItem("events", rr.TextLog(f"goal unreachable: {plan.detail}", level="WARN"), time_s=t))
        return items

    def on_tracks(self, tracks: Tracks) -> list[LogItem]:
        """The tracked movers at the stamp of their scan: discs with ids, and a second's velocity."""
        t = tracks.stamp
        if not tracks.tracks:
            return [LogItem("world/tracks", rr.Clear(recursive=True), time_s=t)]
        points = [(m.x, m.y) for m in tracks.tracks]
        return [
            LogItem(
                "world/tracks",
                rr.Points2D(
                    points,
                    radii=[m.radius for m in tracks.tracks],
                    colors=[TRACK_COLOR],
                    labels=[str(m.id) for m in tracks.tracks],
                ),
                time_s=t,
            ),
            LogItem(
                "world/tracks/velocity",
                rr.Arrows2D(origins=points, vectors=[(m.vx, m.vy) for m in tracks.tracks], colors=[TRACK_COLOR]),
                time_s=t,
            ),
        ]

    def on_scan(self, scan: LaserScan) -> list[LogItem]:
        """The returns in the world frame, with the pose of the odometry of the scan's stamp."""
        pose = self._poses.get(scan.stamp)
        if pose is None:
            self._scans[scan.stamp] = scan
            while len(self._scans) > 8:
                self._scans.popitem(last=False)
            return []
        return self._scan_items(scan, pose)

    def _scan_items(self, scan: LaserScan, pose: Odometry) -> list[LogItem]:
        if scan.stamp == self._last_scan_stamp:  # the same scan re-sent with its odometry (lockstep, priming)
            return []
        self._last_scan_stamp = scan.stamp
        xs, ys, beam = scan_points(scan, pose.x, pose.y, pose.theta)
        ranges = np.maximum(np.asarray(scan.ranges_m)[beam], scan.range_min_m)
        points = rr.Points2D(np.stack([xs, ys], axis=1), radii=[0.015], colors=range_colors(ranges, scan.range_max_m))
        return [LogItem("world/scan", points, time_s=scan.stamp)]

    def on_desired(self, desired: DesiredPose) -> list[LogItem]:
        t = desired.stamp
        origin = [[self._last_pose[0], self._last_pose[1]]] if self._last_pose else [[desired.x, desired.y]]
        forces = {
            "attractive": (desired.f_att_x, desired.f_att_y),
            "repulsive": (desired.f_rep_x, desired.f_rep_y),
            "net": (desired.f_x, desired.f_y),
        }
        items = [LogItem("world/desired_pose", rr.Points2D([[desired.x, desired.y]], radii=[0.02]), time_s=t)]
        if desired.subgoal_x is not None and desired.subgoal_y is not None:
            subgoal = rr.Points2D([[desired.subgoal_x, desired.subgoal_y]], radii=[0.04], colors=[ROUTE_COLOR])
            items.append(LogItem("world/subgoal", subgoal, time_s=t))
        elif desired.route_mode:
            items.append(LogItem("world/subgoal", rr.Clear(recursive=False), time_s=t))
        for name, (fx, fy) in forces.items():
            vector = [[fx * FORCE_SCALE_M_PER_N, fy * FORCE_SCALE_M_PER_N]]
            items.append(LogItem(f"world/forces/{name}", rr.Arrows2D(origins=origin, vectors=vector), time_s=t))
        return items

    def on_command(self, command: Twist) -> list[LogItem]:
        """Plots for one command; a repeated answer to a re-sent odometry is logged once."""
        if command.stamp <= self._last_command_stamp:
            return []
        self._last_command_stamp = command.stamp
        t = command.stamp
        values = {
            "d": command.d,
            "alpha": command.alpha,
            "psi": command.psi,
            "lyapunov_V": command.lyapunov_v,
            "v": command.v,
            "omega": command.omega,
        }
        items = [LogItem(f"plots/{name}", rr.Scalars([value]), time_s=t) for name, value in values.items()]
        if command.safety_stop:
            items.append(LogItem("events", rr.TextLog("collision monitor: stop zone", level="WARN"), time_s=t))
        return items

    def on_summary(self, summary: RunSummary) -> list[LogItem]:
        level = "INFO" if summary.outcome == "reached" else "WARN"
        text = f"run over: {summary.outcome} ({summary.detail}); time to goal {summary.time_to_goal_s} s"
        return [LogItem("events", rr.TextLog(text, level=level), time_s=summary.sim_time_s)]

    def on_alive(self, service: str, alive: bool) -> list[LogItem]:
        text = f"{service} {'up' if alive else 'down'}"
        return [LogItem("events", rr.TextLog(text, level="INFO" if alive else "WARN"), time_s=self._last_stamp)]

    def on_status_change(self, service: str, state: str, detail: str) -> list[LogItem]:
        return [
            LogItem("events", rr.TextLog(f"{service}: {state} {detail}".strip(), level="INFO"), time_s=self._last_stamp)
        ]


def scenario_items(scenario: Scenario) -> list[LogItem]:
    """What a scenario shows beyond its map, static: keep-out zones, speed zones, the mission's waypoints."""
    items = []
    for i, zone in enumerate(scenario.keepout):
        ring = [*zone.points, zone.points[0]]
        items.append(
            LogItem(
                f"world/keepout/{i}",
                rr.LineStrips2D([ring], radii=[0.02], colors=[KEEPOUT_COLOR], labels=["keep-out"]),
                static=True,
            )
        )
    for i, zone in enumerate(scenario.speed_zones):
        ring, label = [*zone.points, zone.points[0]], f"<= {zone.max_speed_mps:g} m/s"
        items.append(
            LogItem(
                f"world/speed_zones/{i}",
                rr.LineStrips2D([ring], radii=[0.015], colors=[SPEED_ZONE_COLOR], labels=[label]),
                static=True,
            )
        )
    if scenario.waypoints:
        points = [[w.x, w.y] for w in scenario.waypoints]
        labels = [f"{k + 1}" for k in range(len(points))]
        items.append(
            LogItem(
                "world/waypoints", rr.Points2D(points, radii=[0.05], colors=[GOAL_COLOR], labels=labels), static=True
            )
        )
    return items


def blueprint() -> rrb.Blueprint:
    """The layout every recording and live view is sent with: the world view large on the left, the
    plots beside it in tabs (navigation, control, quality), the events under them."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name="world"),
            rrb.Vertical(
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/plots/navigation", name="navigation"),
                    rrb.TimeSeriesView(origin="/plots", contents=["/plots/v", "/plots/omega"], name="speeds"),
                    rrb.TimeSeriesView(
                        origin="/plots",
                        contents=["/plots/d", "/plots/alpha", "/plots/psi", "/plots/lyapunov_V"],
                        name="control",
                    ),
                    rrb.TimeSeriesView(origin="/plots/quality", name="quality"),
                ),
                rrb.TextLogView(origin="/events", name="events"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
