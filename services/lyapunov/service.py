"""The controller's Zenoh shell: desired pose + odometry in, cmd_vel out.

A desired pose answers odometry k; the command is computed from that same
odometry k (kept in a short buffer by stamp), so the result does not depend on
which of the two messages arrived first, which keeps lockstep deterministic.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections import OrderedDict

from apfnav.common.codec import Codec
from apfnav.common.keys import Keys
from apfnav.common.messages import DesiredPose, Goal, Odometry, Twist
from apfnav.common.scenario import ScenarioError, load_scenario
from apfnav.common.service import ServiceShell
from apfnav.common.zenoh_session import ConfigError, add_connection_args, options_from_args
from apfnav.services.lyapunov.core import Controller, LyapunovConfig

SERVICE = "lyapunov"
ODOM = Codec(Odometry)
DESIRED = Codec(DesiredPose)
GOAL = Codec(Goal)
#: Odometry kept for matching: far more than the few in flight at once.
ODOM_BUFFER = 64


class LyapunovService:
    def __init__(self, shell: ServiceShell, controller: Controller, goal: Goal | None) -> None:
        self.shell = shell
        self.controller = controller
        self._lock = threading.Lock()
        self._odoms: OrderedDict[float, Odometry] = OrderedDict()
        self._pending: dict[float, DesiredPose] = {}
        self._last_answer: Twist | None = None
        keys = shell.keys
        self._cmd = shell.publisher(keys.cmd_vel)
        shell.subscribe(keys.goal, GOAL, self.on_goal)
        if goal is not None:
            self.on_goal(goal)
        shell.subscribe(keys.odom, ODOM, self.on_odom)
        shell.subscribe(keys.desired_pose, DESIRED, self.on_desired)

    def on_goal(self, goal: Goal) -> None:
        with self._lock:
            self.controller.set_goal(goal)
            self._last_answer = None
        self.shell.set_state("running", f"goal ({goal.x:.2f}, {goal.y:.2f})")

    def on_odom(self, odom: Odometry) -> None:
        with self._lock:
            if odom.stamp in self._odoms and self._odoms[odom.stamp] != odom:
                self._odoms.clear()  # same stamp, other pose: the sim restarted
            self._odoms[odom.stamp] = odom
            while len(self._odoms) > ODOM_BUFFER:
                self._odoms.popitem(last=False)
            desired = self._pending.pop(odom.stamp, None)
        if desired is not None:
            self._answer(odom, desired)

    def on_desired(self, desired: DesiredPose) -> None:
        with self._lock:
            odom = self._odoms.get(desired.stamp)
            if odom is None:
                self._pending[desired.stamp] = desired
                if len(self._pending) > ODOM_BUFFER:
                    self._pending.pop(min(self._pending))
                return
        self._answer(odom, desired)

    def _answer(self, odom: Odometry, desired: DesiredPose) -> None:
        with self._lock:
            last = self._last_answer
            if last is not None and last.stamp == odom.stamp:
                command = last  # a re-sent odometry gets the same answer
            else:
                command = self.controller.command(odom, desired)
                self._last_answer = command
        self._cmd.put(command)
        self.shell.note_stamp(odom.stamp)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", help="take the goal from this scenario (file or name)")
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        options = options_from_args(args)
        keys = Keys(args.ns)
    except (ScenarioError, ConfigError, ValueError) as exc:
        print(f"apfnav lyapunov: {exc}", file=sys.stderr)
        return 2
    controller = Controller(LyapunovConfig())
    with ServiceShell(SERVICE, options, keys) as shell:
        shell.install_signal_handlers()
        LyapunovService(shell, controller, scenario.goal_message() if scenario else None)
        if scenario is None:
            shell.set_state("waiting", "waiting for a goal")
        shell.start_status()
        shell.stop_event.wait()
    return 0
