"""Browser stand-in for ``bench/viewer.py``: one websocket client of a viser server that reads
every message and throws it away, in its own process so that its CPU is not the server's.

It prints "connected" once the first message (the scene's backlog) arrives, then reads until
the server closes the connection or nothing arrives for ``IDLE`` seconds, and prints one JSON
line: messages and bytes received.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

IDLE = 10.0
"""Seconds without a message after which the client gives up."""


def main(argv: Sequence[str] | None = None) -> int:
    """Connect to ``--url`` and drain it."""
    parser = argparse.ArgumentParser(prog="bench/_viser_client.py")
    parser.add_argument("--url", required=True, help="ws://host:port of the viser server")
    args = parser.parse_args(argv)
    messages = received = 0
    protocol = f"viser-v{viser.__version__}"
    with connect(args.url, subprotocols=[protocol], max_size=None) as socket:  # type: ignore[list-item]
        try:
            while True:
                data = socket.recv(timeout=IDLE)
                if messages == 0:
                    print("connected", flush=True)
                messages += 1
                received += len(data)
        except (ConnectionClosed, TimeoutError):
            pass
    print(json.dumps({"messages": messages, "bytes": received}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
