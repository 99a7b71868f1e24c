"""One spelling per idea across every command, read from each command's ``--help`` as a user sees it.

The ideas every command shares: the scenario (positional SCENARIO), the connection (the zenoh
flags, the same help everywhere), the clock (``--lockstep`` / ``--speed X``), the profile
(``--profile``), results (``--summary PATH`` writes JSON, ``--json`` prints it), timeouts (``-timeout-s``,
seconds) and units in every quantity's flag. Former spellings still parse, hidden, with a note.
"""

from __future__ import annotations

import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from apfnav.cli import COMMANDS, run_command

#: An option in a usage line, with its metavar or choices when it takes a value.
OPTION = re.compile(r"(--[a-z][a-z0-9-]*)(?: ([A-Z][A-Z0-9_.|=,:-]*|\{[^}]*\}))?")


def _help(name: str) -> tuple[int, str]:
    done = subprocess.run(
        [sys.executable, "-m", "apfnav", name, "--help"], capture_output=True, text=True, timeout=120, check=False
    )
    return done.returncode, done.stdout


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    with ThreadPoolExecutor(max_workers=4) as pool:
        done = dict(zip(COMMANDS, pool.map(_help, COMMANDS), strict=True))
    for name, (rc, text) in done.items():
        assert rc == 0 and text.startswith(f"usage: apfnav {name}"), (name, rc, text[:300])
    return {name: text for name, (_, text) in done.items()}


def usage(text: str) -> str:
    return " ".join(text.split("\n\n")[0].split())


def options(text: str) -> dict[str, str]:
    """option → its metavar ('' for a switch), from the usage."""
    return {flag: metavar or "" for flag, metavar in OPTION.findall(usage(text))}


def every_option(helps: dict[str, str]) -> dict[str, dict[str, str]]:
    return {name: options(text) for name, text in helps.items()}


def spelled(helps: dict[str, str], pattern: str) -> set[str]:
    """Every option of every command whose name matches ``pattern``."""
    return {flag for opts in every_option(helps).values() for flag in opts if re.search(pattern, flag)}


def test_the_scenario_is_positional_wherever_a_command_takes_one(helps):
    takes = [name for name, text in helps.items() if "SCENARIO" in usage(text)]
    assert {"run", "sim", "apf", "lyapunov", "composed", "bridge", "record", "ros2", "standin", "sweep"} <= set(takes)
    assert "scenarios" in takes  # apfnav scenarios SCENARIO prints that scenario's file
    for name in takes:
        assert not re.search(r"--[a-z-]+ SCENARIO", usage(helps[name])), name  # never a flag's value
    assert spelled(helps, r"scenario|--map$|--world") == set()


def test_the_clock_profile_and_results_have_one_spelling_each(helps):
    assert spelled(helps, r"speed|^--rate$|real-time") == {"--speed"}
    assert spelled(helps, r"lockstep$") == {"--lockstep"}
    assert spelled(helps, r"profile") == {"--profile"}
    assert spelled(helps, r"json|summary|--out$|--output") == {"--json", "--summary", "--out"}
    for name, opts in every_option(helps).items():
        assert opts.get("--summary", "PATH") == "PATH", name
        if "--json" in opts:  # a switch: the JSON goes to stdout
            assert opts["--json"] == "", name
        if "--out" in opts:
            assert name == "report", name  # the one folder of files a command writes
    for name in ("run", "bench", "sweep", "scenarios"):
        assert "--json" in every_option(helps)[name], name


def test_timeouts_and_quantities_carry_their_unit(helps):
    for flag in spelled(helps, r"timeout|time-limit|start-offset|settle"):
        assert flag.endswith("-s"), flag
    for name, opts in every_option(helps).items():
        for flag, metavar in opts.items():
            if metavar == "S":
                assert flag.endswith("-s"), (name, flag)
    # Lengths in metres, angles in radians: the flag says so.
    assert spelled(helps, r"radius|tolerance|theta|offset-x") <= {
        "--robot-radius-m",
        "--tolerance-m",
        "--theta-rad",
        "--scan-offset-x-m",
    }


def test_the_connection_flags_read_the_same_in_every_command(helps):
    def option_help(text: str, flag: str) -> str | None:
        match = re.search(rf"^  {flag}[ ,].*?(?=^  -|\Z)", text.split("zenoh connection:")[-1], re.M | re.S)
        return " ".join(match.group(0).split()) if match else None

    for flag in ("--connect", "--listen", "--ns", "--secure", "--scouting"):
        texts = {t for name in helps if (t := option_help(helps[name], flag)) is not None}
        assert len(texts) == 1, (flag, texts)


@pytest.mark.parametrize(
    ("command", "argv", "dest", "value", "note"),
    [
        ("apf", ["--scenario", "u_trap"], "scenario", "u_trap", "--scenario is now the positional SCENARIO"),
        ("apf", ["--q-star", "0.4"], "q_star_m", 0.4, "--q-star is now --q-star-m"),
        ("lyapunov", ["--stop-distance", "0.1"], "stop_distance_m", 0.1, "--stop-distance is now --stop-distance-m"),
        ("replay", ["b.mcap", "--rate", "2"], "speed", 2.0, "--rate is now --speed"),
        ("replay", ["b.mcap", "--start-offset", "3"], "start_offset_s", 3.0, "--start-offset is now --start-offset-s"),
        ("run", ["--wall-timeout-s", "9"], "timeout_s", 9.0, "--wall-timeout-s is now --timeout-s"),
        ("run", ["--no-remedies"], "vortex", False, "--no-remedies is now --no-goal-factor --no-vortex"),
        ("ros2", ["--map", "u_trap"], "scenario", "u_trap", "--map is now the positional SCENARIO"),
        ("standin", ["--record", "c.json"], "summary", "c.json", "--record is now --summary"),
        ("goal", ["1", "2", "--theta", "0.5"], "theta_rad", 0.5, "--theta is now --theta-rad"),
        ("bridge", ["--robot-radius", "0.3"], "robot_radius", 0.3, "--robot-radius is now --robot-radius-m"),
    ],
)
def test_a_former_spelling_still_works_with_a_one_line_note(command, argv, dest, value, note, capsys, monkeypatch):
    module = __import__(COMMANDS[command][0], fromlist=["main"])
    seen = {}
    monkeypatch.setattr(module, "main", lambda args: seen.setdefault("args", args) and 0)
    assert run_command(command, argv) == 0
    got = getattr(seen["args"], dest)
    assert (str(got) if isinstance(value, str) else got) == value
    if argv == ["--no-remedies"]:
        assert seen["args"].goal_factor is False  # both remedies off
    assert capsys.readouterr().err == f"apfnav {command}: {note}\n"


def test_a_former_spelling_is_hidden_from_help(helps):
    everything = " ".join(usage(text) for text in helps.values())
    formers = ("--scenario ", "--q-star ", "--rate ", "--wall-timeout-s", "--no-remedies", "--map ", "--record PATH")
    for former in formers:
        assert former not in everything, former


def test_a_flag_that_names_a_service_calls_its_value_service(helps):
    for name, opts in every_option(helps).items():
        for flag in ("--planner", "--controller", "--wait-for"):
            if flag in opts:
                assert opts[flag] == "SERVICE", (name, flag, opts[flag])
