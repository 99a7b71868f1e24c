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


class Expected(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The envelope a run should meet; read by tests and benchmarks, ignored by services."""

    outcome: Literal["reached", "stalled", "collision", "timeout"] = "reached"
    max_time_s: PositiveSeconds | None = None
    min_clearance_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None
    goal_tolerance_m: PositiveMetres = 0.05


class Scenario(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: Annotated[str, msgspec.Meta(min_length=1, max_length=128)]
    workspace: Workspace
    start: Pose2D
    goal: GoalSpec
    description: str = ""
    robot_radius: PositiveMetres = WAFFLE_PI_RADIUS_M
    time_limit_s: PositiveSeconds = 120.0
    obstacles: list[Circle] = []
    expected: Expected | None = None

    @property
    def goal_tolerance_m(self) -> float:
        return self.expected.goal_tolerance_m if self.expected else 0.05

    def goal_message(self) -> Goal:
        return Goal(x=self.goal.x, y=self.goal.y, theta=self.goal.theta, tolerance_m=self.goal_tolerance_m)

    def obstacle_map(self) -> ObstacleMap:
        return ObstacleMap(
            workspace=self.workspace,
            xs=[c.x for c in self.obstacles],
            ys=[c.y for c in self.obstacles],
            radii=[c.radius for c in self.obstacles],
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


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a shipped scenario by name (e.g. ``paper_obstacle``)."""
    path = Path(path_or_name)
    if not path.exists() and path.suffix == "" and str(path_or_name) in bundled_scenario_names():
        path = bundled_scenario_dir() / f"{path_or_name}.toml"
    try:
        data = path.read_bytes()
    except OSError as exc:
        names = ", ".join(bundled_scenario_names())
        raise ScenarioError(f"{path}: cannot read scenario ({exc.strerror}); shipped scenarios: {names}") from None
    fmt: Literal["toml", "json"] = "json" if path.suffix.lower() == ".json" else "toml"
    return parse_scenario(data, str(path), fmt)
