"""Serve a fleet live to the Foxglove app over the Foxglove WebSocket protocol (foxglove-sdk's
server): in Foxglove, Open connection → Foxglove WebSocket → ws://HOST:PORT.

Channels, all JSON with a JSON Schema: /foxglove/scene (foxglove.SceneUpdate, Foxglove's 3D
panel: robots at their scenario home plus their displacement, leaders red, the object's springs,
the virtual source; one scene per snapshot), /deformation (D per snapshot [m], for a Plot
panel), and each robot's state and health and the twin's status under their Zenoh keys
(with --scenario, listed from the start).

The bridge only observes, like the viewer: it subscribes to cohesive/<fleet>/** and never
publishes, queries or declares anything others could call. Without --scenario, robots are laid
0.3 m apart along x in snapshot order, and no object is drawn. Ctrl-C or SIGTERM stops it.

examples:
  cohesive foxglove --scenario scenarios/paper.toml
  cohesive foxglove --connect tcp/192.168.1.10:7447 --fleet lab --scenario lab.toml --host 0.0.0.0
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, TextIO

from cohesive.protocols.session import add_network_arguments

if TYPE_CHECKING:
    import foxglove
    from foxglove.websocket import WebSocketServer

DEFAULT_PORT = 8765
"""Foxglove's usual WebSocket port."""
SHUTDOWN_LIMIT = 15.0
"""Seconds the bridge may take to close its session and server after Ctrl-C (a Zenoh session
close can take 10 s when a peer is frozen)."""
IDLE_WAIT = 0.01
"""Wait between two drains of an empty subscription [s]: the most a sample waits to go out."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive foxglove``."""
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port to serve on (default: {DEFAULT_PORT}; 0: any free port)",
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default: 127.0.0.1; 0.0.0.0: every interface)",
    )
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        help="homes, springs and leaders the scene shows (default: none, robots in a row)",
    )
    add_network_arguments(parser, "observer")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Serve until SIGINT or SIGTERM; returns the exit code."""
    import threading

    import foxglove

    from cohesive.agent.process import give_up_after, interrupt_on_sigterm, stop_on_signals
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.scenario import load_scenario
    from cohesive.protocols.session import network_options, open_session
    from cohesive.viewer.foxglove_bridge import Bridge, Subscription
    from cohesive.viewer.scene import layout_of

    if not 0 <= args.port <= 65535:
        raise UserError(f"--port: {args.port} is not a port; use 0–65535")
    layout = layout_of(load_scenario(args.scenario)) if args.scenario else None
    options = network_options(args, "observer")
    context = foxglove.Context()
    stop = threading.Event()
    with interrupt_on_sigterm():  # until the loop, SIGTERM unwinds like Ctrl-C
        server = _serve(args.host, args.port, context)
        try:
            session = open_session(options, "client")
            try:
                bridge = Bridge(context, options.fleet, layout)
                subscription = Subscription(session, options.fleet)
                try:
                    host = f"[{args.host}]" if ":" in args.host else args.host  # IPv6
                    print(
                        f"cohesive foxglove: serving ws://{host}:{server.port} "
                        f"(fleet {options.fleet}); Ctrl-C or SIGTERM ends it",
                        file=sys.stderr,
                        flush=True,
                    )
                    with stop_on_signals(stop.set):
                        while not stop.is_set():
                            if not subscription.pump(bridge):
                                stop.wait(IDLE_WAIT)
                    watch = give_up_after(SHUTDOWN_LIMIT, "cohesive foxglove")
                finally:
                    subscription.close()
            finally:
                session.close()  # type: ignore[no-untyped-call]
        finally:
            server.stop()
    watch.cancel()
    print(
        f"cohesive foxglove: stopped; {bridge.received} messages received, "
        f"{bridge.dropped} dropped, {bridge.scenes} scenes sent",
        file=sys.stderr,
    )
    return 0


def _serve(host: str, port: int, context: foxglove.Context) -> WebSocketServer:
    """foxglove-sdk's WebSocket server on host:port for ``context``; UserError if it cannot
    bind there."""
    import foxglove

    from cohesive.protocols.errors import UserError

    try:
        return foxglove.start_server(name="cohesive", host=host, port=port, context=context)
    except RuntimeError as exc:
        reason = str(exc).removeprefix("FoxgloveError: ").removeprefix("Failed to bind port: ")
        if "in use" in reason:
            raise UserError(
                f"--port: {port} is taken on {host}; choose another port (0: any free port)"
            ) from None
        raise UserError(f"--host: cannot serve on {host}:{port}: {reason}") from None
