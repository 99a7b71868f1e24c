"""Scenario files (TOML, or JSON with the same fields) and their validation.

The schema is docs/contract/scenarios.md. A bad file raises :class:`ScenarioError` naming the
file and the field (msgspec reports the path, e.g. ``$.obstacles[2].radius``),
and unknown fields are refused so a typo does not silently fall back to a default.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, TypeVar

import msgspec

from .messages import Goal, Metres, MissionMode, NavigationGoal, ObstacleMap, PositiveMetres, Radians, Workspace
from .messages import Waypoint as NavigationWaypoint
from .obstacles import OBSTACLE_SOURCES, ObstacleSource

#: The Waffle Pi's firmware radius, used when a scenario gives none.
WAFFLE_PI_RADIUS_M = 0.22
DEFAULT_SCENARIO = "paper_obstacle"

PositiveSeconds = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]


class ScenarioError(ValueError):
    """A scenario that cannot be read or is invalid; the message names file and field."""


class Pose2D(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    x: Metres
    y: Metres
    theta: Radians = 0.0


class GoalSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    x: Metres
    y: Metres
    theta: Radians | None = None
    #: Overrides ``[expected].goal_tolerance_m`` for this goal (a fleet robot's own tolerance).
    tolerance_m: PositiveMetres | None = None


class Circle(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    x: Metres
    y: Metres
    radius: PositiveMetres


class Wall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A line segment: blocks the body and the lidar's beams."""

    x1: Metres
    y1: Metres
    x2: Metres
    y2: Metres

    @property
    def length_m(self) -> float:
        return math.hypot(self.x2 - self.x1, self.y2 - self.y1)


Waypoint = Annotated[list[Metres], msgspec.Meta(min_length=2, max_length=2)]
Speed = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]


class Mover(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A moving circle: constant (vx, vy) reflected at the workspace bounds, back and forth along waypoints,
    or (``goal`` with a ``speed``) a pedestrian walking to its goal and back, avoiding the other pedestrians
    by the social-force model (:mod:`apfnav.common.world`, (W3)).

    The sim moves it and the lidar sees it; the ObstacleMap never lists it.
    """

    x: Metres
    y: Metres
    radius: PositiveMetres
    vx: Speed | None = None
    vy: Speed | None = None
    waypoints: list[Waypoint] | None = None
    speed: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] | None = None
    goal: Waypoint | None = None


class OdometryError(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Wheel odometry's error (``[odometry]``): the sim publishes drifting odometry (D1), as a real
    TurtleBot3's wheels give it; the summary's poses, clearances and collisions stay ground truth."""

    #: Systematic: odometry distance = true distance × (1 + scale_error).
    scale_error: Annotated[float, msgspec.Meta(ge=-0.5, le=0.5)] = 0.0
    #: Random walk of the position, m per √(metre driven), on each axis.
    noise_m_per_sqrt_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    #: Random walk of the heading, rad per √(metre driven).
    heading_noise_rad_per_sqrt_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    #: Seeded: lockstep stays deterministic.
    seed: Annotated[int, msgspec.Meta(ge=0)] = 1


class Lidar(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The simulated 2-D lidar (defaults: TurtleBot3's LDS-01)."""

    rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 5.0
    beams: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 360
    range_min_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e3)] = 0.12
    range_max_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e3)] = 3.5
    noise_std_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.01
    offset_x_m: Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)] = -0.064
    seed: Annotated[int, msgspec.Meta(ge=0)] = 1

    def __post_init__(self) -> None:
        if self.range_min_m >= self.range_max_m:
            raise ValueError("lidar range_min_m must be below range_max_m")


Point = Annotated[list[Metres], msgspec.Meta(min_length=2, max_length=2)]
Polygon = Annotated[list[Point], msgspec.Meta(min_length=3, max_length=1000)]


class KeepoutZone(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A polygon the body must never enter (Nav2's keepout filter): routes avoid it, the field repels
    from its edges, a goal inside it is rejected. Not an obstacle for the sim: entering it is a
    ``keepout_violations`` count."""

    points: Polygon


class SpeedZone(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A polygon with a speed cap (Nav2's speed filter): the controller caps v while the body centre is inside."""

    points: Polygon
    max_speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]


class MissionSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How the ``[[waypoints]]`` are driven: ``stop`` at each (FollowWaypoints) or ``through`` them
    (NavigateThroughPoses), ``loops`` times."""

    mode: MissionMode = "stop"
    loops: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 1


class WaypointSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One waypoint of a mission: where, the heading to reach there, the dwell, its own tolerance."""

    x: Metres
    y: Metres
    theta: Radians | None = None
    wait_s: Annotated[float, msgspec.Meta(ge=0.0, le=86_400.0)] = 0.0
    tolerance_m: PositiveMetres | None = None


class Expected(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The envelope a run should meet; read by tests and benchmarks, ignored by services."""

    outcome: Literal["reached", "stalled", "unreachable", "collision", "timeout"] = "reached"
    max_time_s: PositiveSeconds | None = None
    min_clearance_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None
    goal_tolerance_m: PositiveMetres = 0.05
    #: The planner's obstacle source the scenario is meant for; None: every one (movers need the scan).
    obstacles: ObstacleSource | None = None
    max_keepout_violations: Annotated[int, msgspec.Meta(ge=0)] | None = None
    max_speed_in_zone_mps: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    #: A mission's: how many waypoints are reached.
    waypoints_reached: Annotated[int, msgspec.Meta(ge=0)] | None = None

    @property
    def modes(self) -> tuple[ObstacleSource, ...]:
        """The sources the envelope holds for: a scenario meant for the scan holds layered too (its
        obstacle layer is the scan's), one meant for the map only the map."""
        if self.obstacles is None:
            return OBSTACLE_SOURCES
        return ("scan", "layered") if self.obstacles == "scan" else (self.obstacles,)

    def outcome_for(self, profile: str) -> str:
        """The outcome a run of ``profile`` must reach. ``stalled`` describes a trap of the field itself
        (u_trap): the smooth profile's route leads out of it, so there it is ``reached``."""
        return "reached" if profile == "smooth" and self.outcome == "stalled" else self.outcome


class World(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What a one-robot scenario and a fleet share: the world and the run's limits and envelope."""

    name: Annotated[str, msgspec.Meta(min_length=1, max_length=128)]
    workspace: Workspace
    description: str = ""
    robot_radius: PositiveMetres = WAFFLE_PI_RADIUS_M
    time_limit_s: PositiveSeconds = 120.0
    obstacles: list[Circle] = []
    walls: list[Wall] = []
    movers: list[Mover] = []
    lidar: Lidar = Lidar()
    odometry: OdometryError | None = None
    keepout: list[KeepoutZone] = []
    speed_zones: list[SpeedZone] = []
    expected: Expected | None = None

    def obstacle_map(self) -> ObstacleMap:
        """What the map tells the planner: the static circles and the walls (never the movers)."""
        return ObstacleMap(
            workspace=self.workspace,
            xs=[c.x for c in self.obstacles],
            ys=[c.y for c in self.obstacles],
            radii=[c.radius for c in self.obstacles],
            wall_x1=[w.x1 for w in self.walls],
            wall_y1=[w.y1 for w in self.walls],
            wall_x2=[w.x2 for w in self.walls],
            wall_y2=[w.y2 for w in self.walls],
        )


#: The name of a one-robot scenario's robot: none (its keys are the namespace's own, ``robot/odom``).
SOLO = ""


class Scenario(World, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot in a world: its start and goal. A world of one: :meth:`members` is itself, unnamed."""

    start: Pose2D
    #: Left out with ``[[waypoints]]``: then it is the last waypoint.
    goal: GoalSpec = None  # type: ignore[assignment]
    mission: MissionSpec | None = None
    waypoints: Annotated[list[WaypointSpec], msgspec.Meta(max_length=10_000)] = []

    def __post_init__(self) -> None:
        if self.mission is not None and not self.waypoints:
            raise ValueError("[mission] needs [[waypoints]] - at `$.waypoints`")
        last = self.waypoints[-1] if self.waypoints else None
        derived = None if last is None else GoalSpec(last.x, last.y, last.theta, last.tolerance_m)
        # A copy (msgspec.structs.replace: a time limit changed) passes the goal derived here back in.
        if self.waypoints and self.goal is not None and self.goal != derived:
            raise ValueError("give [goal] or [[waypoints]] (whose last is the goal), not both - at `$.goal`")
        if self.goal is None:
            if derived is None:
                raise ValueError("a scenario needs [goal] or [[waypoints]] - at `$.goal`")
            msgspec.structs.force_setattr(self, "goal", derived)

    @property
    def names(self) -> list[str]:
        return [SOLO]

    @property
    def solo(self) -> bool:
        """A world of one robot, unnamed (its keys are the namespace's own)."""
        return True

    def members(self) -> dict[str, Scenario]:
        return {SOLO: self}

    @property
    def goal_tolerance_m(self) -> float:
        if self.goal.tolerance_m is not None:
            return self.goal.tolerance_m
        return self.expected.goal_tolerance_m if self.expected else 0.05

    def goal_message(self) -> Goal:
        return Goal(x=self.goal.x, y=self.goal.y, theta=self.goal.theta, tolerance_m=self.goal_tolerance_m)

    def navigation_goal(self, robot: str = SOLO) -> NavigationGoal:
        """The scenario's goal for the navigator: its ``[[waypoints]]`` under ``[mission]``, or its one
        ``[goal]``. The id is derived from the scenario's and the robot's names, so every run of it
        sends the same goal (lockstep stays deterministic)."""
        tolerance = self.expected.goal_tolerance_m if self.expected else 0.05
        if self.waypoints:
            points = [
                NavigationWaypoint(w.x, w.y, w.theta, w.wait_s, tolerance if w.tolerance_m is None else w.tolerance_m)
                for w in self.waypoints
            ]
            mission = self.mission or MissionSpec()
            mode, loops = mission.mode, mission.loops
        else:
            g = self.goal
            points, mode, loops = [NavigationWaypoint(g.x, g.y, g.theta, 0.0, self.goal_tolerance_m)], "stop", 1
        goal_id = hashlib.blake2b(f"scenario:{self.name}:{robot}".encode(), digest_size=16).hexdigest()
        return NavigationGoal(goal_id=goal_id, waypoints=points, mode=mode, loops=loops)  # type: ignore[arg-type]

    @property
    def straight_line_m(self) -> float:
        return math.hypot(self.goal.x - self.start.x, self.goal.y - self.start.y)


RobotName = Annotated[str, msgspec.Meta(pattern="^[a-z0-9_]+$", min_length=1, max_length=32)]


class RobotSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot of a fleet (docs/contract/scenarios.md, "Fleets"): its name (its key namespace), start, and
    its goal or its own mission (``waypoints`` with an optional ``mission``), as a one-robot scenario has."""

    name: RobotName
    start: Pose2D
    goal: GoalSpec | None = None
    mission: MissionSpec | None = None
    waypoints: Annotated[list[WaypointSpec], msgspec.Meta(max_length=10_000)] = []


class Fleet(World, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A scenario with ``[[robots]]`` instead of one start and goal: many robots in one world.

    Every robot sees the same obstacles, walls and movers; each is the others' moving obstacle.
    :meth:`member` is the single-robot scenario of one robot (what its planner and controller
    are built from), so everything that works for one robot works for each robot of a fleet.
    """

    robots: Annotated[list[RobotSpec], msgspec.Meta(min_length=1, max_length=10_000)]

    @property
    def names(self) -> list[str]:
        return [robot.name for robot in self.robots]

    @property
    def solo(self) -> bool:
        """A fleet's robots are named, however many (their keys are ``<ns>/<name>/…``)."""
        return False

    def member(self, name: str) -> Scenario:
        """The single-robot scenario of robot ``name`` (the same world, that robot's start and goal)."""
        for robot in self.robots:
            if robot.name == name:
                world = {f: getattr(self, f) for f in World.__struct_fields__}
                return Scenario(
                    **world, start=robot.start, goal=robot.goal, mission=robot.mission, waypoints=robot.waypoints
                )
        raise KeyError(f"{self.name} has no robot {name!r} (robots: {', '.join(self.names)})")

    def members(self) -> dict[str, Scenario]:
        """Every robot's single-robot scenario, in the scenario's order."""
        return {name: self.member(name) for name in self.names}


def _check_fleet(fleet: Fleet) -> None:
    """Each robot as a single-robot scenario, then what only a fleet can get wrong: names, and bodies
    that overlap at the start (a collision before anything moved) or at the goals (one cannot arrive)."""
    names = fleet.names
    for i, name in enumerate(names):
        if name in names[:i]:
            raise ValueError(f"robot name {name!r} is used twice - at `$.robots[{i}].name`")
    members = []
    for i, name in enumerate(names):
        try:
            members.append(fleet.member(name))
            _check_geometry(members[-1])
        except ValueError as exc:
            raise ValueError(str(exc).replace("`$.", f"`$.robots[{i}].", 1)) from None
    contact = 2.0 * fleet.robot_radius
    for what in ("start", "goal"):  # a mission's goal: its last waypoint
        points = [(getattr(m, what).x, getattr(m, what).y) for m in members]
        for i, (xi, yi) in enumerate(points):
            for j in range(i):
                if math.hypot(xi - points[j][0], yi - points[j][1]) < contact:
                    raise ValueError(
                        f"robots {names[j]!r} and {names[i]!r} overlap at their {what}s - at `$.robots[{i}].{what}`"
                    )


def _check_geometry(scenario: Scenario) -> None:
    """Checks that span fields (msgspec validates each field on its own)."""
    ws, r = scenario.workspace, scenario.robot_radius

    def inside(x: float, y: float) -> bool:
        return ws.x_min + r <= x <= ws.x_max - r and ws.y_min + r <= y <= ws.y_max - r

    if not inside(scenario.start.x, scenario.start.y):
        raise ValueError("start: the robot body does not fit inside the workspace there - at `$.start`")
    if not inside(scenario.goal.x, scenario.goal.y):
        raise ValueError("goal: the robot body does not fit inside the workspace there - at `$.goal`")
    for i, w in enumerate(scenario.waypoints):
        if not inside(w.x, w.y):
            at = f"`$.waypoints[{i}]`"
            raise ValueError(f"waypoint {i}: the robot body does not fit inside the workspace there - at {at}")
    for what, zones in (("keepout", scenario.keepout), ("speed_zones", scenario.speed_zones)):
        for i, zone in enumerate(zones):
            if polygon_area(zone.points) < 1e-9:
                raise ValueError(f"{what} {i} has no area (its points are in a line) - at `$.{what}[{i}]`")
    for i, c in enumerate(scenario.obstacles):
        if math.hypot(scenario.start.x - c.x, scenario.start.y - c.y) < c.radius + r:
            raise ValueError(f"start overlaps obstacle {i} - at `$.obstacles[{i}]`")
    for i, wall in enumerate(scenario.walls):
        if wall.length_m < 1e-6:
            raise ValueError(f"wall {i} has zero length - at `$.walls[{i}]`")
        if _segment_distance(scenario.start.x, scenario.start.y, wall) < r:
            raise ValueError(f"start overlaps wall {i} - at `$.walls[{i}]`")
    for i, mover in enumerate(scenario.movers):
        _check_mover(scenario, i, mover)


def polygon_area(points: list[list[float]]) -> float:
    """The shoelace area of a polygon (its points in order, either way round)."""
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    n = len(points)
    return abs(sum(xs[i] * ys[(i + 1) % n] - xs[(i + 1) % n] * ys[i] for i in range(n))) / 2.0


def _segment_distance(x: float, y: float, wall: Wall) -> float:
    sx, sy = wall.x2 - wall.x1, wall.y2 - wall.y1
    t = max(0.0, min(1.0, ((x - wall.x1) * sx + (y - wall.y1) * sy) / (sx * sx + sy * sy)))
    return math.hypot(x - (wall.x1 + t * sx), y - (wall.y1 + t * sy))


def _check_mover(scenario: Scenario, i: int, mover: Mover) -> None:
    at = f"`$.movers[{i}]`"
    by_velocity = mover.vx is not None or mover.vy is not None
    by_goal = mover.goal is not None
    by_waypoints = mover.waypoints is not None or (mover.speed is not None and not by_goal)
    if by_velocity + by_waypoints + by_goal != 1:
        which = "none" if not (by_velocity or by_waypoints or by_goal) else "more than one"
        raise ValueError(
            f"mover {i} needs one of vx/vy, waypoints with a speed, or a goal with a speed; it has {which} - at {at}"
        )
    if by_waypoints and (not mover.waypoints or mover.speed is None):
        raise ValueError(f"mover {i}: waypoints need a speed and at least one point - at {at}")
    ws = scenario.workspace
    r = mover.radius
    if by_goal and mover.speed is None:
        raise ValueError(f"mover {i}: a pedestrian's goal needs a speed - at {at}")
    if mover.goal is not None and not (
        ws.x_min + r < mover.goal[0] < ws.x_max - r and ws.y_min + r < mover.goal[1] < ws.y_max - r
    ):
        raise ValueError(f"mover {i}'s goal does not fit inside the workspace - at {at}")
    if not (ws.x_min + r < mover.x < ws.x_max - r and ws.y_min + r < mover.y < ws.y_max - r):
        raise ValueError(f"mover {i} does not fit inside the workspace at its start - at {at}")
    for j, wall in enumerate(scenario.walls):
        if _segment_distance(mover.x, mover.y, wall) < mover.radius:
            raise ValueError(f"mover {i} starts inside wall {j} - at {at}")


def parse_world(data: bytes | str, source: str, fmt: Literal["toml", "json"]) -> Scenario | Fleet:
    """Parse scenario text, one robot or a fleet (``[[robots]]``); ``source`` names it in errors."""
    try:
        raw = tomllib.loads(data if isinstance(data, str) else data.decode()) if fmt == "toml" else json.loads(data)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: not valid {fmt.upper()}: {exc}") from None
    fleet = isinstance(raw, dict) and "robots" in raw
    try:
        if fleet and ("start" in raw or "goal" in raw):
            raise ValueError("a fleet gives each robot's start and goal under [[robots]], not `start`/`goal`")
        world = msgspec.convert(raw, Fleet if fleet else Scenario)
        _check_fleet(world) if isinstance(world, Fleet) else _check_geometry(world)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return world


def parse_scenario(data: bytes | str, source: str, fmt: Literal["toml", "json"]) -> Scenario:
    """Parse a one-robot scenario; a fleet is refused with a line saying what runs one."""
    return _one_robot(parse_world(data, source, fmt), source)


def _one_robot(world: Scenario | Fleet, source: str) -> Scenario:
    if isinstance(world, Fleet):
        raise ScenarioError(
            f"{source}: a fleet of {len(world.robots)} robots; this command runs one robot "
            f"(fleets run with apfnav run, sim, apf and lyapunov, or one robot with --ns fleet/<name>)"
        )
    return world


def bundled_world_names() -> list[str]:
    """Names of every scenario shipped inside the package (the public suite), fleets included."""
    folder = resources.files(__package__) / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def bundled_scenario_names() -> list[str]:
    """The one-robot scenarios of the suite."""
    return [name for name in bundled_world_names() if not _is_fleet_file(name)]


def bundled_fleet_names() -> list[str]:
    """The fleet scenarios of the suite."""
    return [name for name in bundled_world_names() if _is_fleet_file(name)]


def _is_fleet_file(name: str) -> bool:
    return isinstance(load_world(bundled_scenario_dir() / f"{name}.toml"), Fleet)


def bundled_scenario_dir() -> Path:
    """The folder of the shipped suite (a real folder: the package is never zipped)."""
    return Path(str(resources.files(__package__) / "scenarios"))


def scenario_path(path_or_name: str | Path) -> Path:
    """The file of a scenario given as a path or a shipped name (not checked to exist): ``paper_obstacle``,
    or one beside the suite such as ``next/drift_corridor`` or ``crowds/crowd_cv5``."""
    path = Path(path_or_name)
    if not path.exists() and path.suffix == "":
        shipped = bundled_scenario_dir() / f"{path_or_name}.toml"
        if shipped.is_file():
            path = shipped
    return path


def crowd_scenario_names() -> list[str]:
    """apfnav's own crowd scenarios (``crowds/``, beside the suite: issue 23's movers tracked and predicted)."""
    return sorted(f"crowds/{p.stem}" for p in (bundled_scenario_dir() / "crowds").glob("*.toml"))


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a one-robot scenario file, or a shipped scenario by name (e.g. ``paper_obstacle``)."""
    return _one_robot(load_world(path_or_name), str(scenario_path(path_or_name)))


W = TypeVar("W", "Scenario", "Fleet")


def with_time_limit(world: W, time_limit_s: float | None) -> W:
    """``world`` with its time limit replaced (None: as it is)."""
    return world if time_limit_s is None else msgspec.structs.replace(world, time_limit_s=time_limit_s)


def load_world(path_or_name: str | Path, time_limit_s: float | None = None) -> Scenario | Fleet:
    """Load a scenario file or shipped name, one robot or a fleet (``time_limit_s``: instead of its own)."""
    path = scenario_path(path_or_name)
    try:
        data = path.read_bytes()
    except OSError as exc:
        names = ", ".join(bundled_world_names())
        raise ScenarioError(f"{path}: cannot read scenario ({exc.strerror}); shipped scenarios: {names}") from None
    fmt: Literal["toml", "json"] = "json" if path.suffix.lower() == ".json" else "toml"
    return with_time_limit(parse_world(data, str(path), fmt), time_limit_s)
