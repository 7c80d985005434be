"""Publisher child for ``bench/recorder.py``: it hosts the router the recorder connects to (as
``cohesive up`` does), on loopback, and publishes numbered RobotState payloads round-robin on
robot state keys, as fast as it can.

It prints "listening" once the router is up, waits (bounded) until the recorder's subscription
matches every publisher, publishes with
``CongestionControl.BLOCK`` (so the network drops nothing and any loss is the recorder's), and
prints one JSON line: messages published and the seconds that took. Then it keeps its session
open until its standard input closes: a put returns once the sample is queued, and closing the
session would discard what is still queued. The session is closed on every exit path.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import RobotState, encode
from cohesive.protocols.session import NetworkOptions, open_session

MATCH_TIMEOUT = 10.0
"""Seconds to wait for the recorder's subscription before giving up."""


def robot_keys(fleet: str, count: int) -> list[str]:
    """The state keys of robots r1…r<count>."""
    return [keys.robot_state(fleet, f"r{k + 1}") for k in range(count)]


def payloads(count: int, robots: int) -> list[bytes]:
    """``count`` encoded RobotStates (about 250 B each), message i from robot r<i mod robots + 1>
    at step i."""
    return [
        encode(
            RobotState(
                robot=f"r{i % robots + 1}",
                step=i,
                time=i * 0.03,
                position=(0.0, 0.001 * i, 0.0),
                origin=(0.0, 0.001 * i, 0.0),
                force=(0.0, -0.5, 0.0),
                velocity=(0.0, 0.01, 0.0),
                command_time=i * 0.03,
                hold_after=0.03,
                law="dsr",
                running=True,
            )
        )
        for i in range(count)
    ]


def publish(endpoint: str, fleet: str, count: int, robots: int) -> int:
    """Publish ``count`` messages once every publisher has a match; print the JSON line."""
    data = payloads(count, robots)
    session = open_session(NetworkOptions(listen=(endpoint,)), "router")
    publishers: list[Any] = []
    try:
        print("listening", flush=True)
        block = zenoh.CongestionControl.BLOCK
        for key in robot_keys(fleet, robots):
            publishers.append(session.declare_publisher(key, congestion_control=block))
        give_up = time.monotonic() + MATCH_TIMEOUT
        # matching_status is a MatchingStatus object (its stub says bool)
        while not all(p.matching_status.matching for p in publishers):
            if time.monotonic() > give_up:
                print(json.dumps({"error": "no subscriber matched"}), flush=True)
                return 1
            time.sleep(0.005)  # polling for the subscription, bounded above
        began = time.perf_counter()
        for i, payload in enumerate(data):
            publishers[i % robots].put(payload)
        seconds = time.perf_counter() - began
        print(json.dumps({"published": count, "seconds": seconds}), flush=True)
        sys.stdin.read()  # until the benchmark has what it waits for
        return 0
    finally:
        for publisher in publishers:
            publisher.undeclare()
        session.close()  # type: ignore[no-untyped-call]


def main(argv: Sequence[str] | None = None) -> int:
    """Parse and publish."""
    ap = argparse.ArgumentParser(
        prog="bench/_publish.py",
        description="Publisher child process for bench/recorder.py (not run by hand).",
    )
    ap.add_argument("--listen", metavar="ENDPOINT", required=True, help="the router's endpoint")
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--messages", type=int, required=True)
    ap.add_argument("--robots", type=int, required=True, help="state keys to publish on")
    args = ap.parse_args(argv)
    return publish(args.listen, args.fleet, args.messages, args.robots)


if __name__ == "__main__":
    sys.exit(main())
