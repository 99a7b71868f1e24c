"""``apfnav scenarios [NAME]``: the shipped scenarios, a line each; or one scenario's file.

Without NAME: a table of every scenario shipped with apfnav (name, robots, obstacles, walls,
movers, description) on stdout, ``--json`` the same as a JSON list. With NAME (a shipped name or a
path): that scenario's TOML on stdout, to start a scenario of your own from
(``apfnav scenarios u_trap > mine.toml``). The file format: docs/contract/scenarios.md.
"""

from __future__ import annotations

import argparse
import sys

import msgspec

from apfnav.common.scenario import (
    Fleet,
    Scenario,
    ScenarioError,
    bundled_scenario_dir,
    bundled_world_names,
    load_world,
    scenario_path,
)
from apfnav.tools.progress import aligned


class ScenarioLine(msgspec.Struct, frozen=True):
    """One shipped scenario as the list shows it."""

    name: str
    robots: int
    obstacles: int
    walls: int
    movers: int
    description: str
    path: str


def describe(name: str, world: Scenario | Fleet) -> ScenarioLine:
    robots = 1 if isinstance(world, Scenario) else len(world.robots)
    return ScenarioLine(
        name=name,
        robots=robots,
        obstacles=len(world.obstacles),
        walls=len(world.walls),
        movers=len(world.movers),
        description=world.description,
        path=str(bundled_scenario_dir() / f"{name}.toml"),
    )


def shipped() -> list[ScenarioLine]:
    """Every shipped scenario, one robot first, then the fleets, each by name."""
    lines = [describe(name, load_world(name)) for name in bundled_world_names()]
    return sorted(lines, key=lambda line: (line.robots > 1, line.name))


def table(lines: list[ScenarioLine]) -> str:
    """The list as aligned columns (the description last, as long as it is)."""
    rows = [("NAME", "ROBOTS", "CIRCLES", "WALLS", "MOVERS", "DESCRIPTION")]
    rows += [
        (s.name, str(s.robots), str(s.obstacles), str(s.walls), str(s.movers), s.description) for s in lines
    ]
    return "\n".join(aligned(rows))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", metavar="SCENARIO", help="print this scenario's file instead of the list")
    parser.add_argument("--json", action="store_true", help="print the list as JSON on stdout")


def main(args: argparse.Namespace) -> int:
    if args.name is not None:
        try:
            load_world(args.name)  # a file that does not parse is refused here, with its reason
            sys.stdout.write(scenario_path(args.name).read_text())
        except ScenarioError as exc:
            print(f"apfnav scenarios: {exc}", file=sys.stderr)
            return 2
        return 0
    lines = shipped()
    sys.stdout.write((msgspec.json.encode(lines).decode() if args.json else table(lines)) + "\n")
    return 0
