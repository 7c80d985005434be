"""Foxglove's ``foxglove.SceneUpdate`` (JSON encoding) derived from the network state, so that
a recording opens in Foxglove's 3D panel with the robots and the object.

The structs below describe the subset of the SceneUpdate message this project fills; their JSON
Schema goes into the recording under Foxglove's schema name. Robots are spheres (leaders red,
followers blue), the object is a line list between spring-connected robots, and the virtual
source is a small green sphere. Positions are home + displacement [m; world frame "world"].
Pure: no file, no network.
"""

from __future__ import annotations

import msgspec
import numpy as np
import numpy.typing as npt

from cohesive.protocols.scenario import Scenario

SCHEMA_NAME = "foxglove.SceneUpdate"
TOPIC = "/foxglove/scene"
PERIOD = 0.1
"""Seconds of trial time between two scene updates (about 10 Hz)."""
FRAME = "world"
ROBOT_SIZE = 0.04
"""Sphere diameter of a robot [m]."""

Array = npt.NDArray[np.float64]


class Time(msgspec.Struct, frozen=True):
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
    r: float
    g: float
    b: float
    a: float = 1.0


class SpherePrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    size: Vector3
    color: Color


class LinePrimitive(msgspec.Struct, frozen=True):
    type: int
    """0 strip, 1 loop, 2 list (pairs of points)."""
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: list[Vector3]
    color: Color


class SceneEntity(msgspec.Struct, frozen=True):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time
    frame_locked: bool
    spheres: list[SpherePrimitive] = msgspec.field(default_factory=list)
    lines: list[LinePrimitive] = msgspec.field(default_factory=list)


class SceneEntityDeletion(msgspec.Struct, frozen=True):
    timestamp: Time
    type: int
    """0 the entity with ``id``, 1 every entity of the topic."""
    id: str


class SceneUpdate(msgspec.Struct, frozen=True):
    deletions: list[SceneEntityDeletion]
    entities: list[SceneEntity]


LEADER = Color(0.85, 0.2, 0.2)
FOLLOWER = Color(0.2, 0.45, 0.85)
SOURCE = Color(0.2, 0.75, 0.3, 0.8)
OBJECT = Color(0.95, 0.65, 0.1)
ORIGIN = Pose(Vector3(0.0, 0.0, 0.0))


def schema() -> bytes:
    """The JSON Schema of the SceneUpdate subset written here."""
    return msgspec.json.encode(msgspec.json.schema(SceneUpdate))


def _point(values: Array) -> Vector3:
    return Vector3(float(values[0]), float(values[1]), float(values[2]))


def scene_update(scenario: Scenario, positions: Array, source: Array, stamp_ns: int) -> bytes:
    """The scene for displacements ``positions`` (n × 3) [m] and the source y_d [m], as JSON."""
    homes = np.array([robot.home for robot in scenario.robots], dtype=np.float64)
    world = homes + positions
    time = Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    size = Vector3(ROBOT_SIZE, ROBOT_SIZE, ROBOT_SIZE)
    spheres = [
        SpherePrimitive(
            Pose(_point(world[k])), size, LEADER if robot.leader_stiffness else FOLLOWER
        )
        for k, robot in enumerate(scenario.robots)
    ]
    index = {robot.id: k for k, robot in enumerate(scenario.robots)}
    ends = [world[index[end]] for spring in scenario.springs for end in spring.between]
    leaders = [k for k, robot in enumerate(scenario.robots) if robot.leader_stiffness]
    anchor = homes[leaders[0]] if leaders else np.zeros(3)
    marker = SpherePrimitive(Pose(_point(anchor + source)), Vector3(0.025, 0.025, 0.025), SOURCE)
    forever = Time(0, 0)
    entities = [
        SceneEntity(time, FRAME, "robots", forever, False, spheres=spheres),
        SceneEntity(
            time,
            FRAME,
            "object",
            forever,
            False,
            lines=[LinePrimitive(2, ORIGIN, 0.01, False, [_point(p) for p in ends], OBJECT)],
        ),
        SceneEntity(time, FRAME, "source", forever, False, spheres=[marker]),
    ]
    return msgspec.json.encode(SceneUpdate([], entities))
