"""``apfnav certs DIR``: a private CA and one certificate per identity, for the secure profile."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from apfnav.common.security import IDENTITIES, SecurityError, make_certificates


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="folder for ca.pem and <identity>.pem/.key")
    parser.add_argument("--identity", action="append", help=f"identities (default: {', '.join(IDENTITIES)})")
    parser.add_argument(
        "--router-host",
        action="append",
        help="names/addresses the router is reached at (default: localhost, 127.0.0.1)",
    )
    parser.add_argument("--days", type=int, default=365, help="validity (default 365)")


def main(args: argparse.Namespace) -> int:
    try:
        written = make_certificates(
            args.out,
            tuple(args.identity or IDENTITIES),
            tuple(args.router_host or ("localhost", "127.0.0.1")),
            args.days,
        )
    except (SecurityError, OSError) as exc:
        print(f"apfnav certs: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0
