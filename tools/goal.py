"""``apfnav goal X Y [--theta-rad A] [--wait]`` and ``apfnav goal --cancel [ID]``: talk to the navigator.

A goal is a query on ``<ns>/navigate/goal`` (docs/contract/navigation.md): the navigator accepts it
(preempting the active goal) or rejects it with the reason, at once. With ``--wait`` the feedback is
shown as one line on stderr (the waypoint, distance and time remaining) until the result, which is
printed on stdout (``--json``: the result's JSON). ``--cancel`` ends the active goal (or the one
named).

Exit 0 when the goal is accepted (with ``--wait``: when it succeeds; ``--cancel``: when a goal was
canceled); 1 when it is rejected, fails, nothing was canceled, no router answers or no navigator
answers within ``--timeout-s``; 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
import uuid

import msgspec

from apfnav.common.argtypes import finite_float, positive_float, renamed
from apfnav.common.codec import (
    CANCEL_RESPONSE,
    GOAL_RESPONSE,
    NAVIGATION_FEEDBACK,
    NAVIGATION_RESULT,
    InvalidMessageError,
    encode,
)
from apfnav.common.keys import Keys, NavigateKeys
from apfnav.common.messages import (
    CancelGoal,
    MissionMode,
    NavigationFeedback,
    NavigationGoal,
    NavigationResult,
    Waypoint,
)
from apfnav.common.signals import StopSignals
from apfnav.common.zenoh_session import (
    ConfigError,
    ConnectionOptions,
    add_connection_args,
    open_session,
    options_from_args,
    wait_for_network,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=finite_float, nargs="?", help="goal x, m")
    parser.add_argument("y", type=finite_float, nargs="?", help="goal y, m")
    parser.add_argument("--theta-rad", type=finite_float, metavar="X", help="final heading, rad (default: any)")
    renamed(parser, "--theta", "--theta-rad")
    renamed(parser, "--yaw", "--theta-rad")
    parser.add_argument(
        "--tolerance-m", type=positive_float, default=0.05, metavar="X", help="goal tolerance, m (default 0.05)"
    )
    renamed(parser, "--tolerance", "--tolerance-m")
    parser.add_argument(
        "--cancel",
        nargs="?",
        const="",
        metavar="ID",
        help="cancel the active goal (or the goal with this id) instead of sending one",
    )
    add_follow_arguments(parser)


def add_follow_arguments(parser: argparse.ArgumentParser) -> None:
    """What ``goal`` and ``mission`` share: follow the goal, print JSON, the wait for the navigator."""
    parser.add_argument("--wait", action="store_true", help="follow the goal to its end (feedback on stderr)")
    parser.add_argument("--json", action="store_true", help="print the result (or the answer) as JSON on stdout")
    parser.add_argument(
        "--timeout-s",
        type=positive_float,
        default=3.0,
        metavar="S",
        help="how long to wait for the router and the navigator's answer (default 3)",
    )
    add_connection_args(parser)


def new_goal_id() -> str:
    return uuid.uuid4().hex


def main(args: argparse.Namespace) -> int:
    try:
        options, keys = options_from_args(args), NavigateKeys(Keys(args.ns).namespace)
        if args.cancel is not None:
            if args.x is not None:
                raise ValueError("--cancel takes no X Y")
            cancel = msgspec.convert({"goal_id": args.cancel or None}, CancelGoal)  # a bad id is refused here
            return Navigation(options, keys, args).cancel(cancel)
        if args.x is None or args.y is None:
            raise ValueError("give the goal's X Y (or --cancel)")
        point = Waypoint(x=args.x, y=args.y, theta=args.theta_rad, tolerance_m=args.tolerance_m)
        goal = NavigationGoal(goal_id=new_goal_id(), waypoints=[point])
    except (ConfigError, ValueError, msgspec.ValidationError) as exc:
        print(f"apfnav goal: {exc}", file=sys.stderr)
        return 2
    return Navigation(options, keys, args).send(goal)


def mission_goal(points: list[Waypoint], mode: MissionMode, loops: int) -> NavigationGoal:
    return NavigationGoal(goal_id=new_goal_id(), waypoints=points, mode=mode, loops=loops)


class Navigation:
    """One client session with the navigator: send a goal (and follow it), or cancel one."""

    def __init__(self, options: ConnectionOptions, keys: NavigateKeys, args: argparse.Namespace) -> None:
        self.options, self.keys = options, keys
        self.wait, self.json, self.timeout_s = args.wait, args.json, args.timeout_s
        self.command = "apfnav " + getattr(args, "command", "goal")
        self._result: NavigationResult | None = None
        self._done = threading.Event()
        self._goal_id = ""

    def _fail(self, text: str) -> int:
        print(f"{self.command}: {text}", file=sys.stderr)
        return 1

    def _ask(self, session: object, key: str, payload: bytes) -> bytes | None:
        """The navigator's reply, asking again until ``--timeout-s`` (it may be starting: no queryable yet)."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            replies = session.get(key, payload=payload, timeout=max(0.1, min(remaining, 2.0)))  # type: ignore[attr-defined]
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
            if deadline - time.monotonic() <= 0.1:
                return None
            time.sleep(0.1)

    def send(self, goal: NavigationGoal) -> int:
        self._goal_id = goal.goal_id
        stop = threading.Event()
        signals = StopSignals(stop)
        signals.install()
        try:
            with open_session(self.options) as session:
                wait_for_network(session, self.options, self.timeout_s)
                if self.wait:  # before the goal goes: its first feedback and a fast result are not missed
                    session.declare_subscriber(self.keys.feedback, self._on_feedback)
                    session.declare_subscriber(self.keys.result, self._on_result)
                reply = self._ask(session, self.keys.goal, encode(goal))
                if reply is None:
                    return self._fail(f"no navigator answered on {self.keys.goal} (is apfnav navigator running?)")
                response = GOAL_RESPONSE.decode(reply)
                if not response.accepted:
                    return self._fail(f"goal rejected: {response.reason}")
                if not self.wait:
                    self._print({"goal_id": goal.goal_id, "accepted": True}, f"goal {goal.goal_id} accepted")
                    return 0
                print(f"goal {goal.goal_id} accepted", file=sys.stderr)
                while not stop.is_set() and not self._done.wait(0.1):
                    pass
        except (ConfigError, InvalidMessageError) as exc:
            return self._fail(str(exc))
        if self._result is None:
            print(file=sys.stderr)
            return signals.exit_status(1)
        return self._report(self._result)

    def cancel(self, cancel: CancelGoal) -> int:
        try:
            with open_session(self.options) as session:
                wait_for_network(session, self.options, self.timeout_s)
                reply = self._ask(session, self.keys.cancel, encode(cancel))
                if reply is None:
                    return self._fail(f"no navigator answered on {self.keys.cancel} (is apfnav navigator running?)")
                response = CANCEL_RESPONSE.decode(reply)
        except (ConfigError, InvalidMessageError) as exc:
            return self._fail(str(exc))
        if not response.canceled:
            return self._fail(f"nothing canceled: {response.reason}")
        self._print(msgspec.to_builtins(response), "canceled " + ", ".join(response.canceled))
        return 0

    # -- following ---------------------------------------------------------------------------------
    def _on_feedback(self, sample: object) -> None:
        try:
            feedback = NAVIGATION_FEEDBACK.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except InvalidMessageError:
            return
        if feedback.goal_id == self._goal_id and not self._done.is_set():
            print("\r" + progress_line(feedback), end="", file=sys.stderr, flush=True)

    def _on_result(self, sample: object) -> None:
        try:
            result = NAVIGATION_RESULT.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except InvalidMessageError:
            return
        if result.goal_id == self._goal_id:
            self._result = result
            self._done.set()

    def _report(self, result: NavigationResult) -> int:
        print(file=sys.stderr)
        reached = sum(w.reached_at_s is not None for w in result.waypoints)
        text = f"goal {result.goal_id} {result.state} after {result.navigation_time_s:.2f} s"
        text += f" ({reached} of {len(result.waypoints)} waypoints)" if len(result.waypoints) > 1 else ""
        text += f": {result.reason}" if result.reason else ""
        self._print(msgspec.to_builtins(result), text)
        return 0 if result.state == "succeeded" else 1

    def _print(self, data: object, text: str) -> None:
        if self.json:
            if isinstance(data, dict):
                data.pop("type", None)
            print(json.dumps(data))
        else:
            print(text)


def progress_line(feedback: NavigationFeedback) -> str:
    """``waypoint 2/4 · 3.10 m left · ~14 s left · 8.2 s``: a goal's feedback on one line."""
    parts = [f"waypoint {feedback.waypoint + 1}/{feedback.waypoints}"] if feedback.waypoints > 1 else []
    parts.append(f"{feedback.distance_remaining_m:.2f} m left")
    if feedback.estimated_time_remaining_s is not None:
        parts.append(f"~{feedback.estimated_time_remaining_s:.0f} s left")
    parts.append(f"{feedback.navigation_time_s:.1f} s")
    if feedback.recoveries:
        parts.append(f"{feedback.recoveries} recoveries")
    return " · ".join(parts) + "   "
