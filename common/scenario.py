"""Scenario files (TOML, or JSON with the same fields) and their validation.

The schema is design.md's. A bad file raises :class:`ScenarioError` naming the
file and the field (msgspec reports the path, e.g. ``$.obstacles[2].radius``),
and unknown fields are refused so a typo does not silently fall back to a default.
"""

from __future__ import annotations

import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from .messages import Goal, Metres, ObstacleMap, PositiveMetres, Radians, Workspace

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
    """A moving circle: constant (vx, vy) reflected at the workspace bounds, or back and forth along waypoints.

    The sim moves it and the lidar sees it; the ObstacleMap never lists it.
    """

    x: Metres
    y: Metres
    radius: PositiveMetres
    vx: Speed | None = None
    vy: Speed | None = None
    waypoints: list[Waypoint] | None = None
    speed: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] | None = None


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


ObstacleSource = Literal["map", "scan"]


class Expected(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The envelope a run should meet; read by tests and benchmarks, ignored by services."""

    outcome: Literal["reached", "stalled", "unreachable", "collision", "timeout"] = "reached"
    max_time_s: PositiveSeconds | None = None
    min_clearance_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None
    goal_tolerance_m: PositiveMetres = 0.05
    #: The planner's obstacle source the scenario is meant for; None: both (movers need the scan).
    obstacles: ObstacleSource | None = None

    @property
    def modes(self) -> tuple[ObstacleSource, ...]:
        return ("map", "scan") if self.obstacles is None else (self.obstacles,)

    def outcome_for(self, profile: str) -> str:
        """The outcome a run of ``profile`` must reach. ``stalled`` describes a trap of the field itself
        (u_trap): the smooth profile's route leads out of it, so there it is ``reached``."""
        return "reached" if profile == "smooth" and self.outcome == "stalled" else self.outcome


class Scenario(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: Annotated[str, msgspec.Meta(min_length=1, max_length=128)]
    workspace: Workspace
    start: Pose2D
    goal: GoalSpec
    description: str = ""
    robot_radius: PositiveMetres = WAFFLE_PI_RADIUS_M
    time_limit_s: PositiveSeconds = 120.0
    obstacles: list[Circle] = []
    walls: list[Wall] = []
    movers: list[Mover] = []
    lidar: Lidar = Lidar()
    expected: Expected | None = None

    @property
    def goal_tolerance_m(self) -> float:
        return self.expected.goal_tolerance_m if self.expected else 0.05

    def goal_message(self) -> Goal:
        return Goal(x=self.goal.x, y=self.goal.y, theta=self.goal.theta, tolerance_m=self.goal_tolerance_m)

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

    @property
    def straight_line_m(self) -> float:
        return math.hypot(self.goal.x - self.start.x, self.goal.y - self.start.y)


def _check_geometry(scenario: Scenario) -> None:
    """Checks that span fields (msgspec validates each field on its own)."""
    ws, r = scenario.workspace, scenario.robot_radius

    def inside(x: float, y: float) -> bool:
        return ws.x_min + r <= x <= ws.x_max - r and ws.y_min + r <= y <= ws.y_max - r

    if not inside(scenario.start.x, scenario.start.y):
        raise ValueError("start: the robot body does not fit inside the workspace there - at `$.start`")
    if not inside(scenario.goal.x, scenario.goal.y):
        raise ValueError("goal: the robot body does not fit inside the workspace there - at `$.goal`")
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


def _segment_distance(x: float, y: float, wall: Wall) -> float:
    sx, sy = wall.x2 - wall.x1, wall.y2 - wall.y1
    t = max(0.0, min(1.0, ((x - wall.x1) * sx + (y - wall.y1) * sy) / (sx * sx + sy * sy)))
    return math.hypot(x - (wall.x1 + t * sx), y - (wall.y1 + t * sy))


def _check_mover(scenario: Scenario, i: int, mover: Mover) -> None:
    at = f"`$.movers[{i}]`"
    by_velocity = mover.vx is not None or mover.vy is not None
    by_waypoints = mover.waypoints is not None or mover.speed is not None
    if by_velocity == by_waypoints:
        which = "both" if by_velocity else "neither"
        raise ValueError(f"mover {i} needs either vx/vy or waypoints with a speed, not {which} - at {at}")
    if by_waypoints and (not mover.waypoints or mover.speed is None):
        raise ValueError(f"mover {i}: waypoints need a speed and at least one point - at {at}")
    ws = scenario.workspace
    r = mover.radius
    if not (ws.x_min + r < mover.x < ws.x_max - r and ws.y_min + r < mover.y < ws.y_max - r):
        raise ValueError(f"mover {i} does not fit inside the workspace at its start - at {at}")
    for j, wall in enumerate(scenario.walls):
        if _segment_distance(mover.x, mover.y, wall) < mover.radius:
            raise ValueError(f"mover {i} starts inside wall {j} - at {at}")


def parse_scenario(data: bytes | str, source: str, fmt: Literal["toml", "json"]) -> Scenario:
    """Parse scenario text; ``source`` names it in errors."""
    try:
        raw = tomllib.loads(data if isinstance(data, str) else data.decode()) if fmt == "toml" else json.loads(data)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: not valid {fmt.upper()}: {exc}") from None
    try:
        scenario = msgspec.convert(raw, Scenario)
        _check_geometry(scenario)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return scenario


def bundled_scenario_names() -> list[str]:
    """Names of the scenarios shipped inside the package (the public suite)."""
    folder = resources.files(__package__) / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def bundled_scenario_dir() -> Path:
    """The folder of the shipped suite (a real folder: the package is never zipped)."""
    return Path(str(resources.files(__package__) / "scenarios"))


def scenario_path(path_or_name: str | Path) -> Path:
    """The file of a scenario given as a path or a shipped name (not checked to exist)."""
    path = Path(path_or_name)
    if not path.exists() and path.suffix == "" and str(path_or_name) in bundled_scenario_names():
        path = bundled_scenario_dir() / f"{path_or_name}.toml"
    return path


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a shipped scenario by name (e.g. ``paper_obstacle``)."""
    path = scenario_path(path_or_name)
    try:
        data = path.read_bytes()
    except OSError as exc:
        names = ", ".join(bundled_scenario_names())
        raise ScenarioError(f"{path}: cannot read scenario ({exc.strerror}); shipped scenarios: {names}") from None
    fmt: Literal["toml", "json"] = "json" if path.suffix.lower() == ".json" else "toml"
    return parse_scenario(data, str(path), fmt)
