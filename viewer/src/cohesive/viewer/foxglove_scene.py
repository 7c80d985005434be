"""Foxglove's ``foxglove.SceneUpdate`` (JSON encoding) derived from the network state, so that a
recording or the live bridge opens in Foxglove's 3D panel with the robots and the object.

``schema`` is Foxglove's official JSON Schema of the message, shipped verbatim beside this module
(``foxglove_schemas/SceneUpdate.json``, from ``@foxglove/schemas`` 2.1.0, MIT licence; no Python
package ships Foxglove's JSON Schemas). The structs below follow it and fill every property it
requires. Robots are spheres (leaders red, followers blue) labelled with their ids, the object
is a line list between spring-connected robots, and the virtual source is a small green sphere
at each leader's home plus y_d. Positions are home + displacement [m; world frame "world"].
Pure: no file, no network.
"""

from __future__ import annotations

from functools import cache
from importlib import resources

import msgspec
import numpy as np

from cohesive.protocols.scenario import Scenario
from cohesive.viewer.scene import Floats, Layout, layout_of, source_marks

SCHEMA_NAME = "foxglove.SceneUpdate"
TOPIC = "/foxglove/scene"
PERIOD = 0.1
"""Seconds of trial time between two scene updates in a recording (about 10 Hz)."""
FRAME = "world"
ROBOT_SIZE = 0.04
"""Sphere diameter of a robot [m]."""
SOURCE_SIZE = 0.025
"""Sphere diameter of the virtual source [m]."""
LABEL_SIZE = 0.03
"""Height of a robot's id label [m]."""
LINE_LIST = 2
"""foxglove.LinePrimitive type: pairs of points, one segment each."""


class Time(msgspec.Struct, frozen=True):
    """A time or a duration: whole seconds and nanoseconds (0 … 999 999 999)."""

    sec: int
    nsec: int


class Vector3(msgspec.Struct, frozen=True):
    x: float
    y: float
    z: float


class Quaternion(msgspec.Struct, frozen=True):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class Pose(msgspec.Struct, frozen=True):
    position: Vector3
    orientation: Quaternion = Quaternion()


class Color(msgspec.Struct, frozen=True):
    """RGBA, each 0 … 1."""

    r: float
    g: float
    b: float
    a: float = 1.0


class SpherePrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    size: Vector3
    """Diameters along x, y, z [m]."""
    color: Color


class LinePrimitive(msgspec.Struct, frozen=True):
    type: int
    pose: Pose
    thickness: float
    """[m] (pixels when scale_invariant)."""
    scale_invariant: bool
    points: list[Vector3]
    color: Color
    colors: tuple[()] = ()
    """Per-point colours; empty: ``color`` for every point."""
    indices: tuple[()] = ()
    """Order of the points; empty: as listed."""


class TextPrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    billboard: bool
    """Always faces the camera."""
    font_size: float
    """[m] (pixels when scale_invariant)."""
    scale_invariant: bool
    color: Color
    text: str


class SceneEntity(msgspec.Struct, frozen=True, kw_only=True):
    """One entity; the kinds of primitive it does not use stay empty lists."""

    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time
    """Zero: shown until replaced."""
    frame_locked: bool
    metadata: tuple[()] = ()
    arrows: tuple[()] = ()
    cubes: tuple[()] = ()
    spheres: list[SpherePrimitive] = msgspec.field(default_factory=list)
    cylinders: tuple[()] = ()
    lines: list[LinePrimitive] = msgspec.field(default_factory=list)
    triangles: tuple[()] = ()
    texts: list[TextPrimitive] = msgspec.field(default_factory=list)
    models: tuple[()] = ()


class SceneUpdate(msgspec.Struct, frozen=True):
    deletions: tuple[()]
    entities: list[SceneEntity]


LEADER = Color(0.85, 0.2, 0.2)
FOLLOWER = Color(0.2, 0.45, 0.85)
SOURCE = Color(0.2, 0.75, 0.3, 0.8)
OBJECT = Color(0.95, 0.65, 0.1)
LABEL = Color(1.0, 1.0, 1.0)
ORIGIN = Pose(Vector3(0.0, 0.0, 0.0))
FOREVER = Time(0, 0)


@cache
def schema() -> bytes:
    """Foxglove's official JSON Schema of foxglove.SceneUpdate, as shipped (UTF-8 JSON)."""
    files = resources.files("cohesive.viewer") / "foxglove_schemas" / "SceneUpdate.json"
    return files.read_bytes()


def _point(values: Floats) -> Vector3:
    return Vector3(float(values[0]), float(values[1]), float(values[2]))


def scene_update(scenario: Scenario, positions: Floats, source: Floats, stamp_ns: int) -> bytes:
    """The scene of ``scenario`` for displacements ``positions`` (n × 3) [m] and the source y_d
    [m] at ``stamp_ns`` [ns since the Unix epoch], as JSON."""
    return layout_scene(layout_of(scenario), positions, source, stamp_ns)


def layout_scene(layout: Layout, positions: Floats, source: Floats, stamp_ns: int) -> bytes:
    """The scene of ``layout`` (a row of unnamed robots without a scenario: no labels, no
    object) for displacements ``positions`` (n × 3) [m] and the source y_d [m], as JSON."""
    world = layout.homes + positions
    time = Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    size = Vector3(ROBOT_SIZE, ROBOT_SIZE, ROBOT_SIZE)
    spheres = [
        SpherePrimitive(Pose(_point(world[k])), size, LEADER if leader else FOLLOWER)
        for k, leader in enumerate(layout.leaders)
    ]
    above = np.array([0.0, 0.0, ROBOT_SIZE])
    labels = [
        TextPrimitive(Pose(_point(world[k] + above)), True, LABEL_SIZE, False, LABEL, robot_id)
        for k, robot_id in enumerate(layout.ids)
    ]
    ends = [_point(p) for p in world[layout.springs].reshape(-1, 3)]
    marker = Vector3(SOURCE_SIZE, SOURCE_SIZE, SOURCE_SIZE)
    marks = [SpherePrimitive(Pose(_point(p)), marker, SOURCE) for p in source_marks(layout, source)]
    entities = [
        SceneEntity(
            timestamp=time,
            frame_id=FRAME,
            id="robots",
            lifetime=FOREVER,
            frame_locked=False,
            spheres=spheres,
            texts=labels if layout.known else [],
        ),
        SceneEntity(
            timestamp=time,
            frame_id=FRAME,
            id="object",
            lifetime=FOREVER,
            frame_locked=False,
            lines=[LinePrimitive(LINE_LIST, ORIGIN, 0.01, False, ends, OBJECT)],
        ),
        SceneEntity(
            timestamp=time,
            frame_id=FRAME,
            id="source",
            lifetime=FOREVER,
            frame_locked=False,
            spheres=marks,
        ),
    ]
    return msgspec.json.encode(SceneUpdate((), entities))
