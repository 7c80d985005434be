"""The 3D scene in viser: a handful of nodes whatever the fleet size, updated in bulk.

All robots are one batched mesh (one instance each, coloured by mode, leaders larger and
ringed); the object is one set of line segments coloured by strain; the virtual source is one
point cloud; force arrows are one arrows node. A frame assigns whole arrays, inside one
``atomic`` block so the browser applies them together. Call from one thread (the loop's).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import viser

from cohesive.viewer.frame import Frame
from cohesive.viewer.scene import LEADER_SCALE, Bytes, Floats, Layout

ROBOT_RADIUS = 0.15
"""Robot sphere radius, as a fraction of the typical neighbour distance."""
HALO_RADIUS = 1.5
"""Leader halo radius, relative to a leader's sphere."""
HALO_COLOUR = (240, 190, 0)
SOURCE_COLOUR = (240, 190, 0)
ARROW_COLOUR = (30, 30, 30)
LINE_THICKNESS = 6.0
"""Spring line width [screen pixels]."""
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_LEVELS = np.arange(256) / 255.0
_LINEAR: Bytes = np.round(
    255.0 * np.where(_LEVELS <= 0.04045, _LEVELS / 12.92, ((_LEVELS + 0.055) / 1.055) ** 2.4)
).astype(np.uint8)
"""sRGB byte → linear byte: viser's renderer takes colours as linear and encodes them to sRGB
for the screen, so a colour meant as sRGB passes through this table to be shown as meant."""


def shown_as(colours: Bytes) -> Bytes:
    """The bytes to give viser so that ``colours`` (sRGB) appear on screen."""
    linear: Bytes = _LINEAR[colours]
    return linear


def icosphere() -> tuple[Floats, np.ndarray]:
    """A unit sphere: an icosahedron subdivided once (42 vertices, 80 faces, outward)."""
    p = (1.0 + 5**0.5) / 2.0
    corners = np.array([(0.0, a, b * p) for a in (-1, 1) for b in (-1, 1)])
    vertices = np.concatenate([np.roll(corners, k, axis=1) for k in range(3)])
    edge = np.isclose(np.linalg.norm(vertices[:, None] - vertices[None], axis=2), 2.0)
    faces = []
    for a, b, c in combinations(range(len(vertices)), 3):
        if edge[a, b] and edge[b, c] and edge[a, c]:
            normal = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
            faces.append((a, b, c) if normal @ vertices[a] > 0 else (a, c, b))
    points = list(vertices)
    middle: dict[tuple[int, int], int] = {}

    def between(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in middle:
            middle[key] = len(points)
            points.append((points[a] + points[b]) / 2.0)
        return middle[key]

    finer = []
    for a, b, c in faces:
        ab, bc, ca = between(a, b), between(b, c), between(c, a)
        finer += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    unit = np.array(points)
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    return unit, np.array(finer, dtype=np.uint32)


def _quaternions(n: int) -> Floats:
    return np.tile(_IDENTITY, (n, 1))


class SceneView:
    """The scene nodes of one layout on ``server``; ``show`` pushes a frame."""

    def __init__(self, server: viser.ViserServer, layout: Layout) -> None:
        self._server = server
        self.layout = layout
        scene = server.scene
        radius = ROBOT_RADIUS * layout.spacing
        unit, faces = icosphere()
        n = layout.size
        homes = layout.homes.astype(np.float32)
        scales = np.where(layout.leaders, LEADER_SCALE, 1.0).astype(np.float32)
        self.robots = scene.add_batched_meshes_simple(
            "/robots",
            unit * radius,
            faces,
            _quaternions(n),
            homes,
            batched_scales=scales,
            batched_colors=np.full((n, 3), 150, np.uint8),
        )
        leaders = int(layout.leaders.sum())
        self.halos = None
        if leaders:
            self.halos = scene.add_batched_meshes_simple(
                "/leaders",
                unit * radius * LEADER_SCALE * HALO_RADIUS,
                faces,
                _quaternions(leaders),
                homes[layout.leaders],
                batched_colors=shown_as(np.array(HALO_COLOUR, np.uint8)),
                wireframe=True,
                cast_shadow=False,
            )
        self.springs = None
        if len(layout.springs):
            ends = homes[layout.springs]
            self.springs = scene.add_line_segments(
                "/object",
                ends,
                np.full(ends.shape, 200, np.uint8),
                thickness=LINE_THICKNESS,
                thickness_units="screen",
            )
        self.sources = scene.add_point_cloud(
            "/source",
            np.zeros((max(leaders, 1), 3), np.float32),
            shown_as(np.array(SOURCE_COLOUR, np.uint8)),
            point_size=radius,
            point_shape="diamond",
            precision="float32",
        )
        low, high = layout.bounds
        size = float(np.max(high - low)) + 4.0 * layout.spacing
        self.ground = scene.add_grid(
            "/ground",
            size,
            size,
            cell_size=layout.spacing,
            section_size=5 * layout.spacing,
            position=((low + high) / 2.0) - np.array([0.0, 0.0, radius * LEADER_SCALE]),
        )
        self._arrow_radius = radius / 5.0
        self.arrows: viser.ArrowsHandle | None = None
        self._frame_camera(layout)

    def _frame_camera(self, layout: Layout) -> None:
        """Look at the fleet from the side it moves away from, slightly above."""
        low, high = layout.bounds
        centre = (low + high) / 2.0
        extent = max(float(np.max(high - low)), layout.spacing * 2.0)
        camera = self._server.initial_camera
        camera.look_at = centre
        camera.position = centre + np.array([0.0, -1.1 * extent, 0.9 * extent])
        camera.up = (0.0, 0.0, 1.0)

    def show(self, frame: Frame) -> None:
        """Push ``frame``: only arrays that changed go to the browser."""
        with self._server.atomic():
            self.robots.batched_positions = frame.positions.astype(np.float32)
            self.robots.batched_colors = shown_as(frame.colours)
            if self.halos is not None:
                self.halos.batched_positions = frame.leaders.astype(np.float32)
            if self.springs is not None:
                self.springs.points = frame.segments.astype(np.float32)
                self.springs.colors = shown_as(frame.segment_colours)
            self.sources.points = frame.sources.astype(np.float32)
            self._show_arrows(frame.arrows)

    def _show_arrows(self, arrows: Floats | None) -> None:
        if arrows is None:
            if self.arrows is not None:
                self.arrows.visible = False
            return
        if self.arrows is None:
            self.arrows = self._server.scene.add_arrows(
                "/forces",
                arrows,
                shown_as(np.array(ARROW_COLOUR, np.uint8)),
                shaft_radius=self._arrow_radius,
                head_radius=2.0 * self._arrow_radius,
                head_length=4.0 * self._arrow_radius,
            )
        self.arrows.points = arrows.astype(np.float32)
        self.arrows.visible = True

    def remove(self) -> None:
        """Take every node of this layout out of the scene."""
        for handle in (
            self.robots,
            self.halos,
            self.springs,
            self.sources,
            self.arrows,
            self.ground,
        ):
            if handle is not None:
                handle.remove()
