"""One frame of the 3D view: every array the scene needs, composed from the network state.
Pure; the loop thread composes a frame and the renderer pushes it to the browser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cohesive.viewer import scene
from cohesive.viewer.fleet import FleetState
from cohesive.viewer.scene import Bytes, Floats

ARROW_SPAN = 0.5
"""The longest force arrow, as a fraction of the typical neighbour distance."""


@dataclass
class Options:
    """What the person looking chooses. Set from GUI callbacks (single attribute writes),
    read by the loop thread."""

    forces: bool = False
    """Draw force arrows."""
    strain_full: float = 0.02
    """Strain drawn in full red or blue (0.02 = 2 %)."""


@dataclass(frozen=True)
class Frame:
    """The arrays of one frame; robots in layout order."""

    positions: Floats
    """n × 3 world positions [m]."""
    colours: Bytes
    """n × 3 RGB by mode."""
    modes: np.ndarray
    """n mode codes (``scene.Mode``)."""
    leaders: Floats
    """ℓ × 3 world positions of the leaders [m]."""
    segments: Floats
    """s × 2 × 3 spring end points [m]."""
    segment_colours: Bytes
    """s × 2 × 3 RGB by strain (both ends alike)."""
    sources: Floats
    """Where the virtual source pulls the leaders [m]."""
    arrows: Floats | None
    """n × 2 × 3 force arrows [m], None when not shown."""
    arrow_scale: float
    """Arrow length per newton [m/N]."""


def compose(fleet: FleetState, now: float, options: Options) -> Frame:
    """The frame for the fleet's state at ``now`` [s, the receipt clock]."""
    layout = fleet.layout
    positions = scene.world(layout, fleet.displacements)
    modes = fleet.robot_modes(now)
    colours = scene.MODE_COLOURS[modes]
    moved = fleet.displacements if fleet.displacements is not None else np.zeros_like(positions)
    strain = scene.strain(layout, moved)
    segment_colours = np.repeat(scene.strain_colours(strain, options.strain_full)[:, None], 2, 1)
    source = np.array(fleet.snapshot.source if fleet.snapshot else (0.0, 0.0, 0.0))
    arrows, arrow_scale = None, 0.0
    if options.forces and fleet.forces is not None:
        arrows, arrow_scale = scene.arrows(positions, fleet.forces, ARROW_SPAN * layout.spacing)
    return Frame(
        positions=positions,
        colours=colours,
        modes=modes,
        leaders=positions[layout.leaders],
        segments=scene.segments(layout, positions),
        segment_colours=segment_colours,
        sources=scene.source_marks(layout, source),
        arrows=arrows,
        arrow_scale=arrow_scale,
    )
