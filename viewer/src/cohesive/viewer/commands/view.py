"""Watch a fleet in the browser: robots coloured by mode (running, stopped, fault, lost;
leaders larger and ringed), the object's springs coloured by strain, the virtual source,
optional force arrows, the trial's phase, plots of D(t) and forces, and a health table.
Live from the network, or a recording replayed with play, pause, scrub and speed.

The viewer only observes: it subscribes to cohesive/<fleet>/** and the robots' liveliness, and
never publishes, queries or declares anything others could call. Robots stand at their
scenario home plus their displacement. A replay takes the scenario from the recording's
metadata; live, give --scenario FILE. Without one, robots are laid 0.3 m apart along x in
snapshot order, their ids and the object unknown (only the twin's phase colours them).
Ctrl-C or SIGTERM stops it.

examples:
  cohesive view --scenario scenarios/paper.toml
  cohesive view --replay trial.mcap --port 8081
  cohesive view --connect tcp/192.168.1.10:7447 --fleet lab --scenario lab.toml --host 0.0.0.0
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from cohesive.protocols.session import add_network_arguments

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.viewer.fleet import FleetState
    from cohesive.viewer.playback import Playback


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive view``."""
    parser.add_argument("--replay", metavar="FILE.mcap", help="replay a recording instead")
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        help="homes, springs and leaders (replay: overrides the file's)",
    )
    parser.add_argument(
        "--port", type=int, default=8080, help="HTTP port; the next free one if taken (0: any)"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on")
    add_network_arguments(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Serve the viewer until SIGINT or SIGTERM; returns the exit code."""
    import io
    import threading
    from contextlib import redirect_stdout

    import viser

    from cohesive.agent.process import interrupt_on_sigterm, stop_on_signals
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.scenario import load_scenario
    from cohesive.viewer.app import Viewer

    if not 0 <= args.port <= 65535:
        raise UserError(f"--port: {args.port} is not a port; use 0–65535")
    scenario = load_scenario(args.scenario) if args.scenario else None
    stop = threading.Event()
    with interrupt_on_sigterm(), _source(args, scenario) as source:
        with redirect_stdout(io.StringIO()):  # viser prints a banner; the URL line replaces it
            server = viser.ViserServer(args.host, args.port, label="cohesive", verbose=False)
        try:
            viewer = Viewer(server, source.fleet, source.title, source.playback)
            out.write(f"cohesive view: serving http://{args.host}:{server.get_port()}\n")
            out.flush()
            with stop_on_signals(stop.set):
                viewer.run(source.pump, stop)
        finally:
            with redirect_stdout(io.StringIO()):
                server.stop()
    fleet = source.fleet
    print(
        f"cohesive view: stopped after {viewer.frames} frames; "
        f"{fleet.received} messages received, {fleet.dropped} dropped",
        file=sys.stderr,
    )
    return 0


@contextmanager
def _source(args: argparse.Namespace, scenario: Scenario | None) -> Iterator[Source]:
    """The replay of ``--replay``, or else the live fleet; closed on the way out."""
    if args.replay is not None:
        from cohesive.viewer.playback import Playback
        from cohesive.viewer.replay import Replay

        path = Path(args.replay)
        with Replay(path, scenario) as replay:
            playback = Playback(replay.span)
            fleet = replay.new_fleet()
            name = replay.scenario.name if replay.scenario else replay.fleet_name
            yield Source(
                fleet, lambda: replay.pump(fleet, playback), f"{name} · {path.name}", playback
            )
        return

    import time

    from cohesive.protocols.session import network_options, open_session
    from cohesive.viewer.fleet import FleetState
    from cohesive.viewer.live import LiveFeed
    from cohesive.viewer.scene import layout_of, row_layout

    options = network_options(args)
    fleet = FleetState(layout_of(scenario) if scenario else row_layout(0))
    session = open_session(options, "client")
    try:
        feed = LiveFeed(session, options.fleet)
        try:

            def pump() -> float:
                feed.pump(fleet)
                return time.time()

            title = f"{scenario.name if scenario else 'fleet'} · live {options.fleet}"
            yield Source(fleet, pump, title, None)
        finally:
            feed.close()
    finally:
        session.close()  # type: ignore[no-untyped-call]


@dataclass(frozen=True)
class Source:
    """Where the viewer's state comes from: the FleetState, the call that updates it and
    returns the receipt clock's now [s], the panel title, and the replay clock if any."""

    fleet: FleetState
    pump: Callable[[], float]
    title: str
    playback: Playback | None
