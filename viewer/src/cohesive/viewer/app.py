"""The viewer's loop: about 30 times a second, take what the feed brought, compose a frame and
push it to the browser; refresh the panels 5 times a second.

Runs on the calling thread until ``stop`` is set; the viser server serves on its own threads.
The feed is any callable that updates the FleetState and returns the receipt clock's now [s].
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import viser

from cohesive.viewer.fleet import FleetState
from cohesive.viewer.frame import Options, compose
from cohesive.viewer.gui import Panels
from cohesive.viewer.playback import Playback
from cohesive.viewer.render import SceneView

FRAME_HZ = 30.0
"""Scene updates per second at most."""
PANEL_HZ = 5.0
"""Panel (text and plot) updates per second at most."""


class Viewer:
    """The scene and panels of one fleet on ``server``."""

    def __init__(
        self,
        server: viser.ViserServer,
        fleet: FleetState,
        title: str,
        playback: Playback | None = None,
    ) -> None:
        self.server = server
        self.fleet = fleet
        self.options = Options()
        self.scene = SceneView(server, fleet.layout)
        self.panels = Panels(server, title, self.options, playback)
        self.frames = 0

    def show(self, now: float, panels: bool) -> None:
        """Push one frame for ``now`` [s, receipt clock], and the panels too if asked."""
        if self.fleet.layout is not self.scene.layout:  # a row that grew to the snapshots
            self.scene.remove()
            self.scene = SceneView(self.server, self.fleet.layout)
        frame = compose(self.fleet, now, self.options)
        self.scene.show(frame)
        if panels:
            self.panels.update(self.fleet, frame, now)
        self.frames += 1

    def run(self, feed: Callable[[], float], stop: threading.Event) -> None:
        """Loop until ``stop`` is set, at most FRAME_HZ frames per second (absolute deadlines;
        after a late frame the schedule restarts from then, rather than catching up)."""
        period, panel_period = 1.0 / FRAME_HZ, 1.0 / PANEL_HZ
        next_frame = next_panel = time.monotonic()
        while not stop.is_set():
            now = feed()
            started = time.monotonic()
            refresh = started >= next_panel
            if refresh:
                next_panel = max(next_panel + panel_period, started)
            self.show(now, refresh)
            next_frame += period
            if next_frame < time.monotonic():
                next_frame = time.monotonic() + period
            stop.wait(next_frame - time.monotonic())
