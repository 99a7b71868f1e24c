"""The apfnav command: a missing optional extra is one line saying how to install it, never a traceback."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_a_missing_extra_is_one_line_with_the_install_command():
    code = "import sys; sys.modules['xxhash'] = None; from apfnav.cli import main; raise SystemExit(main(['ros2']))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "apfnav ros2: the ROS 2 bridge needs the ros2 extra (xxhash is missing): pip install 'apfnav[ros2]'"
    ]


def blocked_run(blocked: str, argv: list[str]) -> subprocess.CompletedProcess:
    """``apfnav ARGV`` with module ``blocked`` made unimportable, as when its extra is not installed."""
    code = f"import sys; sys.modules[{blocked!r}] = None; from apfnav.cli import main; raise SystemExit(main({argv!r}))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)


def test_run_with_viewer_flags_but_no_viewer_extra_says_how_to_install_it_before_starting_anything():
    for flag in (["--record", "x.rrd"], ["--view"], ["--serve"]):
        done = blocked_run("rerun", ["run", "paper_obstacle", *flag])
        assert done.returncode == 2, done.stderr
        assert done.stderr.strip().splitlines() == [
            "apfnav run: --record/--view/--serve need the viewer extra: pip install 'apfnav[viewer]'"
        ]


def test_bag_commands_without_the_bag_extra_say_how_to_install_it():
    done = blocked_run("mcap", ["run", "paper_obstacle", "--bag", "x.mcap"])
    assert done.returncode == 2
    assert done.stderr.strip() == "apfnav run: --bag needs the bag extra: pip install 'apfnav[bag]'"
    for command in (["record", "x.mcap"], ["replay", "x.mcap"], ["recover", "a.mcap", "b.mcap"]):
        done = blocked_run("mcap", command)
        assert done.returncode == 2, done.stderr
        assert done.stderr.strip().splitlines() == [
            f"apfnav {command[0]}: bags need the bag extra (mcap is missing): pip install 'apfnav[bag]'"
        ]


def test_a_run_that_ended_without_the_sim_s_summary_is_summarised_by_the_world_s_own_builder():
    from apfnav.common.messages import Odometry
    from apfnav.common.scenario import load_world
    from apfnav.tools.run import error_summary

    last = Odometry(stamp=3.0, x=2.0, y=1.5, theta=0.4)
    alone = error_summary(load_world("paper_obstacle"), "apf exited early", 4.0, last, "lockstep")
    assert (alone.outcome, alone.detail, alone.clock) == ("error", "apf exited early", "lockstep")
    assert (alone.final_x, alone.final_y, alone.sim_time_s, alone.steps) == (2.0, 1.5, 3.0, 150)  # where it was
    assert alone.robots is None and alone.min_clearance_m is None
    fleet = error_summary(load_world("fleet_swap2"), "stopped by signal", 1.0, None)
    assert fleet.outcome == "error" and set(fleet.robots) == {"r1", "r2"}
    assert all(robot.outcome == "error" and robot.steps == 0 for robot in fleet.robots.values())
