"""Watch a fleet in the browser: robots coloured by mode (running, stopped, fault, lost;
leaders larger and ringed), the object's springs coloured by strain, the virtual source,
optional force arrows, the trial's phase, plots of D(t) and forces, and a health table.
Live from the network, or a recording replayed with play, pause, scrub and speed.

The viewer only observes: it subscribes to cohesive/<fleet>/** and the robots' liveliness, and
never publishes, queries or declares anything others could call. Robots stand at their
scenario home plus their displacement. A replay takes the scenario from the recording's
metadata; live, give --scenario FILE. Without one (or when a trial's robots are not the
scenario's), robots are laid 0.3 m apart along x in snapshot order, their ids and the object
unknown (only the twin's phase colours them).

Live, it can start before any router or trial and stays up until Ctrl-C or SIGTERM: it joins
the network as a Zenoh peer that listens nowhere (unless --listen) and connects to --connect
in the background, trying again at least once a second, so it needs no router to start (a
client would fail at once) and rejoins the next router when one goes away (each `cohesive up`
hosts its own). It says on stderr when it waits for the fleet and when a trial begins, and
each new trial of the fleet (the twin ready again, another set of robots, or its steps going
back) clears the scene and plots for it.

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
from cohesive.viewer.serving import DEFAULT_PORT

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.viewer.fleet import FleetState
    from cohesive.viewer.playback import Playback


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive view``."""
    parser.add_argument(
        "--replay",
        metavar="FILE.mcap",
        help="replay a recording of `cohesive record` (default: none: watch live)",
    )
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        help="homes, springs and leaders; for a replay it overrides the file's (default: none "
        "live, the recording's scenario in a replay)",
    )
    parser.add_argument(
        "--port",
        type=int,
        help=f"HTTP port, 0 for any free one; a given port that is taken is an error "
        f"(default: {DEFAULT_PORT}, or the next free port above it)",
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address of this machine to serve on; 0.0.0.0 for every interface "
        "(default: 127.0.0.1)",
    )
    add_network_arguments(parser, "observer")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Serve the viewer until SIGINT or SIGTERM; returns the exit code."""
    import io
    import threading
    from contextlib import redirect_stdout

    import viser

    from cohesive.agent.process import interrupt_on_sigterm, say_ready, stop_on_signals
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.scenario import load_scenario
    from cohesive.viewer.app import Viewer
    from cohesive.viewer.serving import serving_port, url

    port, note = serving_port(args.host, args.port)
    scenario = load_scenario(args.scenario) if args.scenario else None
    stop = threading.Event()
    with interrupt_on_sigterm(), _source(args, scenario) as source:
        with redirect_stdout(io.StringIO()):  # viser prints a banner; the URL line replaces it
            server = viser.ViserServer(args.host, port, label="cohesive", verbose=False)
        try:
            if port and server.get_port() != port and args.port:  # taken since the check
                raise UserError(f"--port: {port} is in use on {args.host}; choose another")
            if note:
                print(f"cohesive view: {note}", file=sys.stderr, flush=True)
            viewer = Viewer(server, source.fleet, source.title, source.playback)
            say_ready(f"cohesive view: serving {url(args.host, server.get_port())}", out)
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

    from cohesive.protocols.session import DEFAULT_ENDPOINT, network_options
    from cohesive.viewer.fleet import FleetState
    from cohesive.viewer.live import LiveFeed, Watch, open_watching
    from cohesive.viewer.scene import layout_of, row_layout

    options = network_options(args, "observer")
    fleet = FleetState(layout_of(scenario) if scenario else row_layout(0))
    if options.connect or not options.config_file:
        where = ", ".join(options.connect or (DEFAULT_ENDPOINT,))
    else:
        where = f"the endpoints of {options.config_file}"
    watch = Watch(options.fleet, where, lambda line: print(line, file=sys.stderr, flush=True))
    session = open_watching(options)
    try:
        feed = LiveFeed(session, options.fleet)
        try:

            def pump() -> float:
                feed.pump(fleet)
                watch.update(fleet, feed.linked())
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
