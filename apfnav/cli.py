"""The ``apfnav`` command: one entry point for every process of the stack.

``apfnav NAME ...`` and ``python -m services.NAME ...`` run the same code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

#: command -> (module with add_arguments(parser) and main(args) -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("apfnav.tools.run", "run a scenario end to end (router + sim + navigator + apf + lyapunov)"),
    "scenarios": ("apfnav.tools.scenarios", "list the shipped scenarios, or print one's file"),
    "router": ("apfnav.services.router.service", "the Zenoh router every service connects to"),
    "sim": ("apfnav.services.sim.service", "the Waffle Pi simulator (owns sim time, publishes odom)"),
    "apf": ("apfnav.services.apf.service", "the potential-field planner (odom -> desired pose)"),
    "lyapunov": ("apfnav.services.lyapunov.service", "the motion controller (desired pose -> cmd_vel)"),
    "navigator": ("apfnav.services.navigator.service", "owns each goal's life: accepts, drives, reports, ends"),
    "localize": ("apfnav.services.localizer.service", "the robot's pose on the map: scans matched to it (map_pose)"),
    "composed": ("apfnav.services.composed", "the whole graph in one process, every message on the bus"),
    "sweep": ("apfnav.tools.sweep", "run a grid of gains over scenarios, composed, in parallel; a table or CSV"),
    "bridge": ("apfnav.services.rerun_bridge.service", "log the robot's topics to Rerun (file, viewer, web)"),
    "ros2": ("apfnav.services.ros2_bridge.service", "ROS 2 over rmw_zenoh: drive a TurtleBot3, or mirror the sim"),
    "standin": ("apfnav.tools.standin", "a TurtleBot3 stand-in talking rmw_zenoh (tests, demos)"),
    "record": ("apfnav.services.recorder.service", "record the bus into an MCAP bag (Foxglove, Rerun, ROS 2 tools)"),
    "replay": ("apfnav.tools.replay", "replay a bag onto the bus, or step by step into a fresh planner (regression)"),
    "recover": ("apfnav.tools.recover", "rewrite a bag whose recorder was killed into a whole one"),
    "report": ("apfnav.tools.report", "PNG figures of a recorded run (.rrd or .mcap: trajectory, Figs. 10-11)"),
    "view": ("apfnav.tools.view", "serve a recording in the web viewer (or open it natively)"),
    "goal": ("apfnav.tools.goal", "send the navigator a goal (--wait: follow it), or cancel one"),
    "mission": ("apfnav.tools.mission", "send the navigator a mission file's waypoints and follow it"),
    "certs": ("apfnav.tools.certs", "make the secure profile's CA and certificates"),
    "health": ("apfnav.tools.health", "exit 0 if a service is alive (for healthchecks)"),
    "bench": ("apfnav.tools.bench.cli", "measure latency, throughput, APF cost and navigation quality"),
}


def _module(name: str):  # noqa: ANN202 - a module object
    return importlib.import_module(COMMANDS[name][0])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="apfnav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        try:
            module = _module(name)
        except ImportError as exc:  # the viewer extra (rerun-sdk, matplotlib) is not installed
            sub.add_parser(name, help=f"{help_text} [unavailable: {exc.name} is not installed]")
            continue
        module.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def run_command(name: str, argv: Sequence[str] | None = None) -> int:
    """Run one command with its own argument parser (``python -m services.NAME``)."""
    try:
        module = _module(name)
    except ImportError as exc:  # an optional extra is missing: one line saying how to install it
        hint = "" if "pip install" in str(exc) else " (pip install 'apfnav[viewer]' for the viewer commands)"
        print(f"apfnav {name}: {exc}{hint}", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog=f"apfnav {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    status = _main(module, parser, argv)
    from apfnav.common.service import exit_if_close_hung  # loaded by every service already

    exit_if_close_hung(status)
    return status


def _main(module, parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:  # noqa: ANN001
    try:
        # Intermixed: a positional may follow options (apfnav record out.mcap --connect E paper_obstacle).
        args = parser.parse_intermixed_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad flags, 0 on --help
        return int(exc.code or 0)
    return module.main(args)


#: A command whose reader closed the pipe (``apfnav run --json | head -c 1``) exits as a program killed by
#: SIGPIPE does, 128 + 13, instead of with a traceback.
EXIT_BROKEN_PIPE = 141


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        try:
            return run_command(argv[0], argv[1:])
        except BrokenPipeError:
            # Later writes (and the interpreter's last flush) go nowhere instead of raising again.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_BROKEN_PIPE
    try:
        build_parser().parse_args(argv)  # no valid command: prints the usage, or --help
    except SystemExit as exc:
        return int(exc.code or 0)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
