"""The viewer's side panel in viser: trial status, plots of D(t) and forces, the health table,
view options, and (for a replay) play, pause, scrub and speed.

``update`` is called by the loop thread. GUI callbacks run on viser's threads and only set
``Options`` attributes or call the thread-safe ``Playback`` methods.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot

from cohesive.viewer.fleet import FleetState
from cohesive.viewer.frame import Frame, Options
from cohesive.viewer.panels import health_markdown, status_markdown
from cohesive.viewer.playback import SPEEDS, Playback

PLOT_POINTS = 600
"""Most points per plotted series (longer series are thinned evenly)."""
_EMPTY = np.zeros(0)


def _plot(
    gui: viser.GuiApi, title: str, unit: str, labels: tuple[str, ...]
) -> viser.GuiUplotHandle:
    """A uPlot chart of numeric seconds (not dates) against ``labels`` series in ``unit``."""
    colours = ("#1f77b4", "#d62728", "#2ca02c")
    series: list[viser.uplot.Series] = [{"label": "t [s]"}]
    series += [{"label": label, "stroke": colours[k], "width": 2} for k, label in enumerate(labels)]
    return gui.add_uplot(
        (_EMPTY,) * (1 + len(labels)),
        tuple(series),
        title=title,
        scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
        axes=({"label": "t [s]"}, {"label": unit}),
        aspect=1.6,
    )


class Panels:
    """The GUI of one viewer; ``playback`` adds the replay controls."""

    def __init__(
        self, server: viser.ViserServer, title: str, options: Options, playback: Playback | None
    ) -> None:
        gui = server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.main_panel.dock_right()
        self._title = title
        self._playback = playback
        self.slider: viser.GuiSliderHandle[float] | None = None
        if playback is not None:
            self._replay_controls(gui, playback)
        with gui.add_folder("Trial"):
            self.status = gui.add_markdown("waiting for the fleet…")
        with gui.add_folder("Plots"):
            self.deformation = _plot(gui, "deformation D(t)", "D [m]", ("D [m]",))
            self.force = _plot(gui, "robot forces", "‖f‖ [N]", ("max ‖f‖ [N]", "mean ‖f‖ [N]"))
        with gui.add_folder("View"):
            arrows = gui.add_checkbox("force arrows", options.forces)
            strain = gui.add_slider(
                "full colour strain [%]", 0.5, 50.0, 0.5, 100 * options.strain_full
            )
            self.arrow_note = gui.add_markdown("")

            @arrows.on_update
            def _(event: viser.GuiEvent[viser.GuiCheckboxHandle]) -> None:
                options.forces = event.target.value

            @strain.on_update
            def _(event: viser.GuiEvent[viser.GuiSliderHandle[float]]) -> None:
                options.strain_full = event.target.value / 100.0

        with gui.add_folder("Health"):
            self.health = gui.add_markdown("")

    def _replay_controls(self, gui: viser.GuiApi, playback: Playback) -> None:
        with gui.add_folder("Replay"):
            buttons = gui.add_button_group("playback", ("Play", "Pause"))
            first, last = playback.span
            self.slider = gui.add_slider("time [s]", first, max(last, first + 1e-3), 0.01, first)
            speed = gui.add_dropdown("speed", [f"{s:g}×" for s in SPEEDS], initial_value="1×")

        @buttons.on_click
        def _(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if event.target.value == "Play":
                playback.play()
            else:
                playback.pause()

        @self.slider.on_update
        def _(event: viser.GuiEvent[viser.GuiSliderHandle[float]]) -> None:
            if event.client is not None:  # a person moved it (the loop's own moves have none)
                playback.seek(event.target.value)

        @speed.on_update
        def _(event: viser.GuiEvent[viser.GuiDropdownHandle[str]]) -> None:
            playback.set_speed(float(event.target.value.rstrip("×")))

    def update(self, fleet: FleetState, frame: Frame, now: float) -> None:
        """Refresh the text and plots from the fleet's state at ``now`` [s, receipt clock]."""
        title = self._title
        if self._playback is not None:
            position, playing, speed = self._playback.state()
            title += f" · {'playing' if playing else 'paused'} at {speed:g}×"
            if self.slider is not None:
                # viser's stub types the getter only; assignment is its documented way in
                self.slider.value = round(position, 2)  # type: ignore[misc]
        self.status.content = status_markdown(fleet, frame.modes, title)
        self.health.content = health_markdown(fleet, frame.modes, now)
        shown = fleet.snapshot.time if fleet.snapshot is not None else -np.inf
        rows = fleet.series.until(shown, PLOT_POINTS)
        self.deformation.data = (rows[:, 0], rows[:, 1])
        self.force.data = (rows[:, 0], rows[:, 2], rows[:, 3])
        self.arrow_note.content = (
            f"arrows: {frame.arrow_scale:.3g} m per N" if frame.arrows is not None else ""
        )
