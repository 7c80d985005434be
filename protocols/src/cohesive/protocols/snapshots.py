"""A Snapshot's arrays, decoded and checked in one place for every reader (launcher, recorder,
report, viewer, replay, Foxglove bridge).

``Snapshot.positions`` and ``Snapshot.forces`` are bytes: n robots × 3 little-endian float64,
row-major. ``snapshot_arrays`` is the only way to read them: it raises ``MessageError``, naming
the field, unless both hold whole 3-vectors of finite numbers, for the same robots, as many as
the reader expects. Pure; the arrays are read-only views of the message's bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cohesive.protocols.messages import MessageError, Snapshot

Array = npt.NDArray[np.float64]
VECTOR_BYTES = 24
"""One robot's 3-vector in a snapshot array: three little-endian float64."""


@dataclass(frozen=True)
class SnapshotArrays:
    """The arrays of one valid snapshot, in scenario order, shape (robots, 3) each."""

    positions: Array
    """Displacement of every robot [m; world frame]."""
    forces: Array
    """Spring force on every robot [N; world frame]."""

    @property
    def robots(self) -> int:
        """How many robots the snapshot holds."""
        return len(self.positions)


def snapshot_arrays(snapshot: Snapshot, robots: int | None = None) -> SnapshotArrays:
    """The positions [m] and forces [N] of ``snapshot``; MessageError, naming the field, unless
    each holds whole 3-vectors of finite numbers for one or more robots, the same robots in
    both, and ``robots`` of them when it is given."""
    positions = _vectors(snapshot.positions, "positions")
    forces = _vectors(snapshot.forces, "forces")
    if len(forces) != len(positions):
        raise MessageError(
            f"snapshot forces: {len(forces)} robots, but positions has {len(positions)}"
        )
    if robots is not None and len(positions) != robots:
        raise MessageError(f"snapshot positions: {len(positions)} robots, expected {robots}")
    return SnapshotArrays(positions, forces)


def _vectors(raw: bytes, field: str) -> Array:
    if not raw or len(raw) % VECTOR_BYTES:
        raise MessageError(
            f"snapshot {field}: {len(raw)} bytes; allowed: a positive multiple of "
            f"{VECTOR_BYTES} (one 3-vector of float64 per robot)"
        )
    vectors = np.frombuffer(raw, dtype="<f8").reshape(-1, 3)
    finite = np.isfinite(vectors).all(axis=1)
    if not finite.all():
        raise MessageError(
            f"snapshot {field}: a non-finite number (robot index {int(np.argmin(finite))})"
        )
    return vectors
