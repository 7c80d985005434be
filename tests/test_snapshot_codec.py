"""``snapshot_arrays``, the one reader of a Snapshot's arrays: it gives back the arrays that were
packed, and rejects, naming the field, a non-finite number, bytes that are not whole 3-vectors,
positions and forces of different robots, and another robot count than expected."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from cohesive.protocols.messages import MessageError, Snapshot
from cohesive.protocols.snapshots import snapshot_arrays


def packed(positions: np.ndarray, forces: np.ndarray) -> Snapshot:
    """A snapshot of these arrays, packed by hand as the protocol says: little-endian float64."""
    return Snapshot(
        step=3,
        time=0.09,
        positions=struct.pack(f"<{positions.size}d", *positions.flat),
        forces=struct.pack(f"<{forces.size}d", *forces.flat),
        deformation=0.0,
        source=(0.0, 0.0, 0.0),
    )


Y = np.arange(12, dtype=np.float64).reshape(4, 3) * 0.01
F = -np.arange(12, dtype=np.float64).reshape(4, 3) * 0.1


def test_the_arrays_are_those_packed_robot_by_robot() -> None:
    arrays = snapshot_arrays(packed(Y, F), 4)
    assert arrays.robots == 4
    assert arrays.positions.shape == arrays.forces.shape == (4, 3)
    assert arrays.positions.tolist() == Y.tolist()
    assert arrays.forces.tolist() == F.tolist()
    assert snapshot_arrays(packed(Y, F)).robots == 4  # no expected count: as many as it holds


def _with(array: np.ndarray, row: int, value: float) -> np.ndarray:
    changed = array.copy()
    changed[row, 1] = value
    return changed


@pytest.mark.parametrize(
    ("positions", "forces", "robots", "message"),
    [
        (_with(Y, 2, np.nan), F, 4, "snapshot positions: a non-finite number (robot index 2)"),
        (Y, _with(F, 0, np.inf), 4, "snapshot forces: a non-finite number (robot index 0)"),
        (Y, _with(F, 3, -np.inf), None, "snapshot forces: a non-finite number (robot index 3)"),
        (np.vstack([Y, Y[:1]]), F[:3], None, "snapshot forces: 3 robots, but positions has 5"),
        (Y, F, 5, "snapshot positions: 4 robots, expected 5"),
        (Y[:0], F[:0], None, "snapshot positions: 0 bytes"),
    ],
    ids=["nan", "inf", "-inf", "robots differ", "count", "empty"],
)
def test_a_bad_snapshot_is_a_message_error_naming_its_field(
    positions: np.ndarray, forces: np.ndarray, robots: int | None, message: str
) -> None:
    with pytest.raises(MessageError) as raised:
        snapshot_arrays(packed(positions, forces), robots)
    assert str(raised.value).startswith(message)


@pytest.mark.parametrize("extra", [1, 8, 23])
def test_bytes_that_are_not_whole_vectors_are_refused(extra: int) -> None:
    good = packed(Y, F)
    for field in ("positions", "forces"):
        raw = getattr(good, field) + bytes(extra)
        bad = Snapshot(
            step=0,
            time=0.0,
            positions=raw if field == "positions" else good.positions,
            forces=raw if field == "forces" else good.forces,
            deformation=0.0,
            source=(0.0, 0.0, 0.0),
        )
        with pytest.raises(MessageError, match=f"snapshot {field}: {96 + extra} bytes; allowed"):
            snapshot_arrays(bad)
