"""``apfnav view FILE.rrd``: serve a recording in the web viewer on 127.0.0.1 (or ``--spawn`` it natively)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from apfnav.common.processes import ProcessGroup
from apfnav.common.signals import StopSignals
from apfnav.services.rerun_bridge.service import disable_rerun_analytics, rerun_executable, start_server


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="a .rrd file (e.g. from apfnav run --record)")
    parser.add_argument("--spawn", action="store_true", help="open the native viewer instead (needs a display)")
    parser.add_argument("--bind", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    parser.add_argument("--grpc-port", type=int, help="gRPC port (default: a free one)")
    parser.add_argument("--web-port", type=int, help="web viewer port (default: a free one)")


def main(args: argparse.Namespace) -> int:
    if not args.recording.is_file():
        print(f"apfnav view: {args.recording}: no such file", file=sys.stderr)
        return 2
    if args.spawn:
        disable_rerun_analytics()
        return subprocess.call([rerun_executable(), str(args.recording)])
    signals = StopSignals().install()
    stop = signals.event
    with ProcessGroup(env=dict(os.environ)) as group:
        _, web_url = start_server(group, args.bind, args.grpc_port, args.web_port, recording=args.recording)
        print(f"apfnav view: {args.recording} at {web_url} (Ctrl-C to stop)", flush=True)
        while not stop.is_set() and group.get("rerun-server").exited() is None:
            stop.wait(0.2)
    return signals.exit_status()
