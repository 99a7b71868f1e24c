"""``apfnav mission FILE.toml [--wait]``: send the navigator a mission's waypoints (one goal).

The file holds ``[mission]`` (``mode``: ``stop`` or ``through``; ``loops``) and ``[[waypoints]]``
(``x``, ``y``; optional ``theta``, ``wait_s``, ``tolerance_m``), as a scenario writes them
(docs/contract/scenarios.md, "Missions"); a whole scenario file works too (its waypoints, or its
goal). Exit codes as ``apfnav goal``'s.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path
from typing import Annotated

import msgspec

from apfnav.common.keys import Keys, NavigateKeys
from apfnav.common.messages import NavigationGoal, Waypoint
from apfnav.common.scenario import MissionSpec, ScenarioError, WaypointSpec, load_scenario
from apfnav.common.zenoh_session import ConfigError, options_from_args
from apfnav.tools.goal import Navigation, add_follow_arguments, new_goal_id

DEFAULT_TOLERANCE_M = 0.05


class MissionFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A mission on its own: how, and where."""

    waypoints: Annotated[list[WaypointSpec], msgspec.Meta(min_length=1, max_length=10_000)]
    mission: MissionSpec = MissionSpec()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE", help="a mission (or scenario) TOML file")
    add_follow_arguments(parser)


def load_mission(path: Path) -> NavigationGoal:
    """The goal a mission or scenario file gives (a fresh id); ScenarioError naming file and field."""
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read it ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    if "workspace" in raw:  # a whole scenario
        return msgspec.structs.replace(load_scenario(path).navigation_goal(), goal_id=new_goal_id())
    try:
        mission = msgspec.convert(raw, MissionFile)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    points = [
        Waypoint(w.x, w.y, w.theta, w.wait_s, DEFAULT_TOLERANCE_M if w.tolerance_m is None else w.tolerance_m)
        for w in mission.waypoints
    ]
    return NavigationGoal(
        goal_id=new_goal_id(), waypoints=points, mode=mission.mission.mode, loops=mission.mission.loops
    )


def main(args: argparse.Namespace) -> int:
    args.command = "mission"
    try:
        goal = load_mission(args.file)
        options, keys = options_from_args(args), NavigateKeys(Keys(args.ns).namespace)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav mission: {exc}", file=sys.stderr)
        return 2
    return Navigation(options, keys, args).send(goal)
