"""``apfnav goal X Y [--theta RAD]``: put a new goal on ``<ns>/goal``."""

from __future__ import annotations

import argparse
import sys
import time

from apfnav.common.codec import Codec, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Goal
from apfnav.common.zenoh_session import ConfigError, add_connection_args, open_session, options_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=float, help="goal x, m")
    parser.add_argument("y", type=float, help="goal y, m")
    parser.add_argument("--theta", type=float, help="final heading, rad")
    parser.add_argument("--tolerance", type=float, default=0.05, help="goal tolerance, m (default 0.05)")
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        goal = Goal(x=args.x, y=args.y, theta=args.theta, tolerance_m=args.tolerance)
        payload = encode(goal)
        Codec(Goal).decode(payload)  # the same validation the services apply
        options = options_from_args(args)
        keys = Keys(args.ns)
    except (ConfigError, ValueError) as exc:
        print(f"apfnav goal: {exc}", file=sys.stderr)
        return 2
    with open_session(options) as session:
        time.sleep(0.5)  # let the session meet the router and the subscribers first
        session.put(keys.goal, payload)
        time.sleep(0.2)
    print(f"goal ({goal.x}, {goal.y}) put on {keys.goal}")
    return 0
