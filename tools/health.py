"""``apfnav health SERVICE``: exit 0 if that service's liveliness token is on the network (container healthchecks)."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from apfnav.common.argtypes import positive_float
from apfnav.common.keys import Keys
from apfnav.common.zenoh_session import ConfigError, add_connection_args, open_session, options_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("service", help="service name: router, sim, apf, lyapunov, rerun_bridge")
    parser.add_argument(
        "--timeout-s", type=positive_float, default=3.0, metavar="S", help="how long to wait for an answer (default 3)"
    )
    add_connection_args(parser, default_mode="client")


def main(args: argparse.Namespace) -> int:
    try:
        # A health check must answer: bound the wait for the router as well as the query.
        options = dataclasses.replace(options_from_args(args), connect_timeout_ms=int(args.timeout_s * 1000))
        keys = Keys(args.ns)
    except (ConfigError, ValueError) as exc:
        print(f"apfnav health: {exc}", file=sys.stderr)
        return 2
    try:
        with open_session(options) as session:
            if args.service == "router":
                alive = bool(session.info.routers_zid())
            else:
                replies = session.liveliness().get(keys.alive(args.service), timeout=args.timeout_s)
                alive = any(reply.ok is not None for reply in replies)
    except ConfigError as exc:
        print(f"apfnav health: {exc}", file=sys.stderr)
        return 1
    print(f"{args.service}: {'alive' if alive else 'not alive'}")
    return 0 if alive else 1
