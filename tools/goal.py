"""``apfnav goal X Y [--theta-rad RAD]``: put a new goal on ``<ns>/goal``, for a planner that listens.

Exit 0 once the goal is put with a subscriber on the key; 1 when no router answers or nobody
subscribes within ``--timeout-s`` (the goal is then not sent: no one would have heard it); 2 on
bad input.
"""

from __future__ import annotations

import argparse
import sys
import time

from apfnav.common.argtypes import finite_float, positive_float, renamed
from apfnav.common.codec import Codec, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Goal
from apfnav.common.zenoh_session import (
    ConfigError,
    add_connection_args,
    open_session,
    options_from_args,
    wait_for_network,
    wait_matched,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=finite_float, help="goal x, m")
    parser.add_argument("y", type=finite_float, help="goal y, m")
    parser.add_argument("--theta-rad", type=finite_float, metavar="X", help="final heading, rad (default: any)")
    renamed(parser, "--theta", "--theta-rad")
    parser.add_argument(
        "--tolerance-m", type=positive_float, default=0.05, metavar="X", help="goal tolerance, m (default 0.05)"
    )
    renamed(parser, "--tolerance", "--tolerance-m")
    parser.add_argument(
        "--timeout-s",
        type=positive_float,
        default=3.0,
        metavar="S",
        help="how long to wait for the router and a subscriber (default 3)",
    )
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    try:
        goal = Goal(x=args.x, y=args.y, theta=args.theta_rad, tolerance_m=args.tolerance_m)
        payload = encode(goal)
        Codec(Goal).decode(payload)  # the same validation the services apply
        options = options_from_args(args)
        keys = Keys(args.ns)
    except (ConfigError, ValueError) as exc:
        print(f"apfnav goal: {exc}", file=sys.stderr)
        return 2
    try:
        deadline = time.monotonic() + args.timeout_s  # one wait in all: for the router, then a subscriber
        with open_session(options) as session:
            wait_for_network(session, options, args.timeout_s)
            publisher = session.declare_publisher(keys.goal)
            if not wait_matched([publisher], max(0.0, deadline - time.monotonic())):
                raise ConfigError(f"nobody subscribes to {keys.goal} (is a planner running?): the goal was not sent")
            publisher.put(payload)
            time.sleep(0.2)  # let it leave before the session closes
    except ConfigError as exc:
        print(f"apfnav goal: {exc}", file=sys.stderr)
        return 1
    print(f"goal ({goal.x}, {goal.y}) put on {keys.goal}")
    return 0
