"""Zenoh ping-pong children for ``bench/lockstep.py``, both clients of a router on loopback.

``echo`` answers every sample on ``<prefix>/ping`` with the same payload on ``<prefix>/pong``,
from the subscriber callback (the least work an answer can take). ``ping`` sends one sample,
waits for its echo (callback → queue, as the twin waits for robot states), and repeats; it
prints one JSON line: round trips per second of each timed batch and RTT percentiles [µs].
``spin`` keeps one core busy (no Zenoh) until SIGTERM/SIGINT or ``ECHO_LIFETIME``. With
``--secure DIR`` the Zenoh roles connect over mTLS as ``--identity`` of that key folder.

Both Zenoh roles close their session on every exit path; SIGTERM and SIGINT end them cleanly.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence
from types import FrameType
from typing import Any

import zenoh

from cohesive.protocols.session import NetworkOptions, open_session

PAYLOAD_BYTES = 100
"""Size of each ping [B], about a lockstep Tick's or RobotState's."""
FIRST_ECHO_TIMEOUT = 10.0
"""Seconds the pinger waits for the echo to come up before giving up."""
REPLY_TIMEOUT = 2.0
"""Seconds one round trip may take before the pinger gives up."""
WARMUP = 200
"""Untimed round trips before the timed batches."""
ECHO_LIFETIME = 300.0
"""Seconds after which an echo nobody stopped exits by itself."""


def _stop_event() -> threading.Event:
    """An event set by SIGTERM or SIGINT."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)
    return stop


def _close(session: zenoh.Session, entities: list[Any]) -> None:
    for entity in entities:
        entity.undeclare()
    session.close()  # type: ignore[no-untyped-call]


def echo(options: NetworkOptions, prefix: str) -> int:
    """Answer pings until SIGTERM/SIGINT (or ``ECHO_LIFETIME``)."""
    stop = _stop_event()
    session = open_session(options, "client")
    entities: list[Any] = []
    try:
        pong = session.declare_publisher(f"{prefix}/pong")
        entities.append(pong)
        entities.insert(
            0, session.declare_subscriber(f"{prefix}/ping", lambda s: pong.put(s.payload))
        )
        print("ready", flush=True)
        stop.wait(ECHO_LIFETIME)
    finally:
        _close(session, entities)
    return 0


def spin() -> int:
    """Busy-loop until SIGTERM/SIGINT or ``ECHO_LIFETIME``, so the machine's cores stay awake."""
    stop = _stop_event()
    end = time.monotonic() + ECHO_LIFETIME
    while not stop.is_set() and time.monotonic() < end:
        pass
    return 0


def _percentile(sorted_values: list[float], q: float) -> float:
    index = min(len(sorted_values) - 1, max(0, round(q / 100 * (len(sorted_values) - 1))))
    return sorted_values[index]


def ping(options: NetworkOptions, prefix: str, count: int, batches: int) -> int:
    """Time ``batches`` batches of ``count`` round trips; print the JSON report."""
    stop = _stop_event()
    session = open_session(options, "client")
    replies: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    entities: list[Any] = []
    try:
        entities.append(
            session.declare_subscriber(
                f"{prefix}/pong", lambda s: replies.put(s.payload.to_bytes())
            )
        )
        out = session.declare_publisher(f"{prefix}/ping")
        entities.append(out)
        padding = bytes(PAYLOAD_BYTES - 8)
        seq = 0

        def round_trip(timeout: float) -> float | None:
            """One round trip [s], or None if no echo within ``timeout``."""
            nonlocal seq
            seq += 1
            began = time.perf_counter()
            out.put(seq.to_bytes(8, "little") + padding)
            deadline = began + timeout
            while True:
                left = deadline - time.perf_counter()
                if left <= 0.0 or stop.is_set():
                    return None
                try:
                    answer = replies.get(timeout=min(left, 0.1))
                except queue.Empty:
                    continue
                if int.from_bytes(answer[:8], "little") == seq:
                    return time.perf_counter() - began

        give_up = time.monotonic() + FIRST_ECHO_TIMEOUT
        while round_trip(0.05) is None:
            if stop.is_set() or time.monotonic() > give_up:
                print(json.dumps({"error": "no echo"}), flush=True)
                return 1
        for _ in range(WARMUP):
            round_trip(REPLY_TIMEOUT)
        rates: list[float] = []
        rtts: list[float] = []
        for _ in range(batches):
            began = time.perf_counter()
            for _ in range(count):
                rtt = round_trip(REPLY_TIMEOUT)
                if rtt is None:
                    print(json.dumps({"error": f"no echo within {REPLY_TIMEOUT} s"}), flush=True)
                    return 1
                rtts.append(rtt)
            rates.append(count / (time.perf_counter() - began))
        rtts.sort()
        report = {
            "rates": rates,
            "p50_us": 1e6 * _percentile(rtts, 50),
            "p99_us": 1e6 * _percentile(rtts, 99),
        }
        print(json.dumps(report), flush=True)
        return 0
    finally:
        _close(session, entities)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one role."""
    ap = argparse.ArgumentParser(
        prog="bench/_echo.py",
        description="Zenoh ping-pong child processes for bench/lockstep.py (not run by hand).",
    )
    ap.add_argument("role", choices=("echo", "ping", "spin"))
    ap.add_argument("--connect", metavar="ENDPOINT", help="the router (echo, ping)")
    ap.add_argument("--prefix", default="bench/pingpong", help="key prefix")
    ap.add_argument("--count", type=int, default=2000, help="round trips per batch (ping)")
    ap.add_argument("--batches", type=int, default=3, help="timed batches (ping)")
    ap.add_argument("--secure", metavar="DIR", help="mTLS with this key folder (echo, ping)")
    ap.add_argument("--identity", default="operator", help="whose keys with --secure")
    args = ap.parse_args(argv)
    if args.role == "spin":
        return spin()
    if args.connect is None:
        ap.error(f"{args.role} needs --connect")
    options = NetworkOptions(connect=(args.connect,))
    if args.secure:
        options = NetworkOptions(secure=args.secure).joining(args.connect, args.identity)
    if args.role == "echo":
        return echo(options, args.prefix)
    return ping(options, args.prefix, args.count, args.batches)


if __name__ == "__main__":
    sys.exit(main())
