"""Host a Zenoh router from Python (zenohd is not installable here) until Ctrl-C.

Agents, the twin, recorders and viewers on other machines connect to it as clients. It listens
on tcp/127.0.0.1:7447 unless --listen says otherwise; for a fleet network give the address of
the interface the robots reach. With --secure DIR (cohesive keys init) it serves mTLS only and
enforces the fleet's access control: each identity may do its own part and nothing else.
Plain links off loopback need --insecure.

examples:
  cohesive router
  cohesive router --secure fleet-keys --listen tls/192.168.1.10:7447
  cohesive router --listen tcp/0.0.0.0:7447 --zenoh-config fleet-router.json5 --insecure
"""

from __future__ import annotations

import argparse
import sys
import threading
from typing import TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.protocols.session import add_router_arguments

SHUTDOWN_LIMIT = 5.0
"""Seconds closing the router's session may take (Zenoh's close waits for a frozen client);
then it exits all the same."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive router``."""
    add_router_arguments(parser)
    add_rt_priority_argument(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Route until SIGINT or SIGTERM; returns the exit code."""
    from cohesive.agent.process import give_up_after, stop_on_signals, wait_on_main_thread
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.protocols.session import open_session, router_options
    from cohesive.twin.security.acl import router_settings

    options = router_options(args)
    apply_rt_priority(args.rt_priority)  # Zenoh's threads, which carry the trial's traffic
    done = threading.Event()
    with stop_on_signals(done.set):
        session = open_session(options, "router", router_settings(options))
        try:
            out.write(f"router listening on {', '.join(options.listening)}\n")
            out.flush()
            wait_on_main_thread(done)
        finally:
            watch = give_up_after(SHUTDOWN_LIMIT, "cohesive router")
            session.close()  # type: ignore[no-untyped-call]
            watch.cancel()
    print("router stopped", file=sys.stderr)
    return 0
