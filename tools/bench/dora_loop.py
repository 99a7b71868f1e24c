"""The same three-hop loop as the bare-Zenoh reference, as a dora-rs dataflow of Python nodes.

sim → planner → controller → sim, the same msgspec payloads, trivial compute,
paced by dora's 20 ms timer (or in lockstep: the next odometry leaves as soon
as the command answering the last one arrives). The sim node measures odom k
sent → cmd k received and writes its samples as JSON to ``$APFNAV_DORA_OUT``.
Used by ``apfnav bench`` only when the optional ``dora-rs`` and ``dora-rs-cli``
packages are installed.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from apfnav.common.codec import Codec, encode
from apfnav.common.messages import DesiredPose, Odometry, Twist

ODOM = Codec(Odometry)
DESIRED = Codec(DesiredPose)
TWIST = Codec(Twist)
WARM_UP_STEPS = 25


def dataflow_yaml(steps: int, lockstep: bool) -> str:
    """The dataflow description: each node is this module run by this interpreter."""
    tick = "dora/timer/millis/500" if lockstep else "dora/timer/millis/20"

    def node(role: str, inputs: dict[str, str], output: str) -> str:
        lines = [
            f"  - id: {role}",
            f"    path: {sys.executable}",
            f"    args: -m apfnav.tools.bench.dora_loop {role} {steps} {'lockstep' if lockstep else 'paced'}",
            "    inputs:",
        ]
        lines += [f"      {name}: {source}" for name, source in inputs.items()]
        lines += ["    outputs:", f"      - {output}"]
        return "\n".join(lines)

    return (
        "nodes:\n"
        + "\n".join(
            [
                node("sim", {"tick": tick, "cmd": "controller/cmd"}, "odom"),
                node("planner", {"odom": "sim/odom"}, "desired"),
                node("controller", {"desired": "planner/desired"}, "cmd"),
            ]
        )
        + "\n"
    )


def _payload(event: dict) -> bytes:
    value = event["value"]
    return value.to_numpy(zero_copy_only=False).tobytes() if hasattr(value, "to_numpy") else bytes(value)


def _send(node, output: str, message: object) -> None:  # noqa: ANN001 - dora.Node
    import pyarrow as pa

    node.send_output(output, pa.array(list(encode(message)), type=pa.uint8()))


def run(role: str, steps: int, lockstep: bool) -> None:
    from dora import Node

    node = Node()
    if role == "planner":
        for event in node:
            if event["type"] == "INPUT":
                odom = ODOM.decode(_payload(event))
                _send(node, "desired", DesiredPose(stamp=odom.stamp, x=odom.x, y=odom.y, theta=odom.theta))
        return
    if role == "controller":
        for event in node:
            if event["type"] == "INPUT":
                desired = DESIRED.decode(_payload(event))
                _send(node, "cmd", Twist(stamp=desired.stamp, v=0.1, omega=0.0))
        return
    sent_at: dict[int, float] = {}
    latencies: list[float] = []
    k = 0
    started = None
    ticks_after_last = 0

    def send_next() -> None:
        nonlocal k
        k += 1
        sent_at[k] = time.perf_counter()
        _send(node, "odom", Odometry(stamp=k * 0.02, x=0.0, y=0.0, theta=0.0))

    for event in node:
        if event["type"] != "INPUT":
            continue
        if event["id"] == "tick":
            if started is None:
                started = time.perf_counter()
                send_next()
            elif not lockstep and k < steps:
                send_next()
            elif k >= steps:
                ticks_after_last += 1
                if ticks_after_last > (2 if lockstep else 50):
                    break  # answers that never came (dora drops inputs past its queue size) are lost
        elif event["id"] == "cmd":
            now = time.perf_counter()
            seq = round(TWIST.decode(_payload(event)).stamp / 0.02)
            if seq in sent_at:
                sample = now - sent_at.pop(seq)
                if seq > WARM_UP_STEPS:  # the first steps meet nodes still starting (a burst, drops)
                    latencies.append(sample)
            if lockstep and k < steps:
                send_next()
            if k >= steps and not sent_at:
                break
    elapsed = time.perf_counter() - (started or time.perf_counter())
    out = os.environ.get("APFNAV_DORA_OUT")
    if out:
        Path(out).write_text(json.dumps({"latency_s": latencies, "steps_per_s": len(latencies) / elapsed}))


if __name__ == "__main__":
    run(sys.argv[1], int(sys.argv[2]), sys.argv[3] == "lockstep")
