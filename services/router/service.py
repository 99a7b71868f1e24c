"""``apfnav router``: zenoh's router mode in a small Python process.

There is no ``zenohd`` on PyPI or Debian; zenoh-python's router mode is the
same router. It is the rendezvous point: services connect to it and, with
gossip scouting, learn each other's endpoints and link directly.
"""

from __future__ import annotations

import argparse
import sys

from apfnav.common.service import setup_logging
from apfnav.common.signals import StopSignals, wait_until_stopped
from apfnav.common.zenoh_session import ConfigError, add_connection_args, open_session, options_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_connection_args(parser, default_mode="router")


def main(args: argparse.Namespace) -> int:
    log = setup_logging("router")
    try:
        options = options_from_args(args, identity="router")
    except (ConfigError, ValueError) as exc:
        print(f"apfnav router: {exc}", file=sys.stderr)
        return 2
    if options.mode != "router":
        print("apfnav router: --mode must be router", file=sys.stderr)
        return 2
    signals = StopSignals().install()
    try:
        session = open_session(options)
    except ConfigError as exc:
        print(f"apfnav router: {exc}", file=sys.stderr)
        return 2
    with session:
        listen = ", ".join(options.listen) or "tcp/127.0.0.1:7447"
        log.info("router %s listening on %s", session.zid(), listen)
        # On stderr: a launcher's stdout is its result (apfnav run --json | jq), and children share it.
        print(f"apfnav router listening on {listen}", file=sys.stderr, flush=True)
        wait_until_stopped(signals.event)
    return signals.exit_status()
