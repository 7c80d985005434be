"""What the 3D view shows, as arrays: pure functions from the network state to positions,
colours and segments, one array per kind of thing for every robot at once (no per-robot
objects, so thousands of robots cost a few numpy operations per frame).

Positions are world coordinates [m]: a robot's scenario home plus its displacement. Without a
scenario the homes, springs and leaders are unknown: robots are laid ``ROW_SPACING`` apart along
x in snapshot order and no object is drawn. Colours are RGB bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np
import numpy.typing as npt

from cohesive.protocols.scenario import Scenario

Floats = npt.NDArray[np.float64]
Bytes = npt.NDArray[np.uint8]
Ints = npt.NDArray[np.intp]
Bools = npt.NDArray[np.bool_]

ROW_SPACING = 0.3
"""Distance between robots laid in a row when no scenario gives their homes [m]."""
MIN_REST = 0.01
"""Springs shorter than this at rest have their strain taken relative to it [m]."""


class Mode(IntEnum):
    """What a robot is doing, as far as the viewer can tell; indexes ``MODE_COLOURS``."""

    RUNNING = 0
    STOPPED = 1
    FAULT = 2
    LOST = 3


MODE_COLOURS: Bytes = np.array(
    [[46, 160, 67], [150, 150, 150], [230, 120, 20], [200, 30, 160]], dtype=np.uint8
)
"""RGB per Mode: running green, stopped grey, fault orange, lost magenta."""
LEADER_SCALE = 1.6
"""Leaders are drawn this much larger than followers (and ringed by a halo)."""


@dataclass(frozen=True)
class Layout:
    """The fixed part of the view: who the robots are, where home is, which springs join them.

    Arrays index robots in scenario (= snapshot) order.
    """

    ids: list[str]
    homes: Floats
    """n × 3 undeformed positions [m; world frame]."""
    leaders: Bools
    """n flags: robots with a spring to the virtual source."""
    springs: Ints
    """s × 2 robot indices joined by a spring."""
    rest: Floats
    """s rest lengths: distance between the two homes [m]."""
    name: str
    known: bool
    """False for a row laid out without a scenario (ids, springs and leaders unknown)."""

    @property
    def size(self) -> int:
        """Number of robots."""
        return len(self.ids)

    @property
    def spacing(self) -> float:
        """A typical distance between neighbours [m]: the median rest length (the row spacing
        when there are no springs)."""
        long_enough = self.rest[self.rest >= MIN_REST]
        return float(np.median(long_enough)) if long_enough.size else ROW_SPACING

    @property
    def bounds(self) -> tuple[Floats, Floats]:
        """Lowest and highest home per axis [m]; both the origin when there are no robots."""
        if not self.size:
            return np.zeros(3), np.zeros(3)
        return self.homes.min(axis=0), self.homes.max(axis=0)

    @cached_property
    def index(self) -> dict[str, int]:
        """Robot id → row in every per-robot array."""
        return {rid: k for k, rid in enumerate(self.ids)}


def layout_of(scenario: Scenario) -> Layout:
    """The layout a scenario file describes."""
    ids = scenario.robot_ids
    index = {rid: k for k, rid in enumerate(ids)}
    homes = np.array([robot.home for robot in scenario.robots], dtype=np.float64)
    springs = np.array(
        [(index[a], index[b]) for a, b in (s.between for s in scenario.springs)], dtype=np.intp
    ).reshape(-1, 2)
    rest = np.linalg.norm(homes[springs[:, 1]] - homes[springs[:, 0]], axis=1)
    leaders = np.array([robot.leader_stiffness is not None for robot in scenario.robots])
    return Layout(ids, homes, leaders, springs, rest, scenario.name, known=True)


def row_layout(n: int) -> Layout:
    """n robots ``ROW_SPACING`` apart along x, named #0…#n−1 in snapshot order, no springs."""
    homes = np.zeros((n, 3))
    homes[:, 0] = ROW_SPACING * np.arange(n)
    springs = np.zeros((0, 2), dtype=np.intp)
    return Layout(
        [f"#{k}" for k in range(n)], homes, np.zeros(n, bool), springs, np.zeros(0), "", False
    )


def world(layout: Layout, displacements: Floats | None) -> Floats:
    """n × 3 world positions [m]: home plus displacement (home alone before any snapshot)."""
    return layout.homes if displacements is None else layout.homes + displacements


def strain(layout: Layout, displacements: Floats) -> Floats:
    """Each spring's extension in the object model relative to its rest length: the norm of
    the two ends' displacement difference (what the spring's force is proportional to) over
    the rest length, negative when it shortens the spring (0.01 = 1 %). Displacements [m]."""
    a, b = layout.springs[:, 0], layout.springs[:, 1]
    extension = displacements[b] - displacements[a]
    axis = layout.homes[b] - layout.homes[a]
    size: Floats = np.linalg.norm(extension, axis=1)
    shortens = np.einsum("ij,ij->i", extension, axis) < 0
    signed: Floats = np.where(shortens, -size, size) / np.maximum(layout.rest, MIN_REST)
    return signed


_COMPRESSED = np.array([40.0, 90.0, 220.0])
_NEUTRAL = np.array([90.0, 90.0, 90.0])
_STRETCHED = np.array([220.0, 40.0, 40.0])


def strain_colours(values: Floats, full: float) -> Bytes:
    """RGB per spring: dark grey at rest, red when stretched and blue when compressed, saturating at
    ``full`` (a fraction, e.g. 0.05 for 5 %)."""
    t = np.clip(values / max(full, 1e-12), -1.0, 1.0)[:, None]
    far = np.where(t > 0, _STRETCHED, _COMPRESSED)
    colours: Bytes = (_NEUTRAL + np.abs(t) * (far - _NEUTRAL)).astype(np.uint8)
    return colours


def modes(
    running: Bools, faulted: Bools, lost: Bools, reported: Bools, phase: str | None
) -> npt.NDArray[np.int8]:
    """Mode per robot. A robot that reports its own state (an agent) is lost, faulted, running
    or stopped as it says; one that does not (virtual, simulated in the twin) follows the
    twin's phase: running while it runs, faulted if the twin failed, otherwise stopped."""
    twin_mode = {"running": Mode.RUNNING, "failed": Mode.FAULT}.get(phase or "", Mode.STOPPED)
    own = np.where(faulted, Mode.FAULT, np.where(running, Mode.RUNNING, Mode.STOPPED))
    return np.where(lost, Mode.LOST, np.where(reported, own, twin_mode)).astype(np.int8)


def segments(layout: Layout, positions: Floats) -> Floats:
    """s × 2 × 3 end points of every spring [m]."""
    return positions[layout.springs]


def arrows(positions: Floats, forces: Floats, length: float) -> tuple[Floats, float]:
    """n × 2 × 3 arrows from each robot along its force, the largest ``length`` long [m], and
    the scale used [m/N] (0 when every force is zero)."""
    largest = float(np.max(np.linalg.norm(forces, axis=1), initial=0.0))
    scale = length / largest if largest > 0 else 0.0
    return np.stack([positions, positions + scale * forces], axis=1), scale


def source_marks(layout: Layout, source: Floats) -> Floats:
    """Where the virtual source pulls each leader: leader home + y_d [m]; at y_d alone when no
    leader is known."""
    homes = layout.homes[layout.leaders]
    return homes + source if len(homes) else source[None, :]
