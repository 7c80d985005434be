"""The C firmware's frame codec (firmware/cohesive_link.c) against the Python codec, through the
golden frames they share (firmware/tests/golden_frames.txt): the file is what the Python codec
encodes; the C decoder reads every valid frame to the same fields and rejects every malformed
one; the C encoder makes the same bytes from the fields, and the Python decoder reads them."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from cohesive.protocols.serial_link import FrameError, crc16, decode_frame
from tests.firmware_c import build
from tests.firmware_golden import PATH, canonical, lines

GOLDEN = Path(PATH).read_text(encoding="utf-8").splitlines()


@pytest.fixture(scope="module")
def c_golden(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, str]]:
    """name → (the C decoder's canonical form, the C encoder's hex) of each golden frame."""
    program = build(
        tmp_path_factory.mktemp("golden") / "golden", ["tests/golden.c", "cohesive_link.c"]
    )
    done = subprocess.run(
        [str(program)], input="\n".join(GOLDEN) + "\n", capture_output=True, text=True, check=True
    )
    result = {}
    for line in done.stdout.splitlines():
        name, rest = line.split(" ", 1)
        decoded, encoded = rest.rsplit(" ", 1)
        result[name] = (decoded, encoded)
    return result


def _entries() -> list[tuple[str, str, str]]:
    return [tuple(line.split(" ", 2)) for line in GOLDEN]  # type: ignore[misc]


def _python(hex_frame: str) -> str:
    try:
        seq, message = decode_frame(bytes.fromhex(hex_frame))
    except FrameError:
        return "bad"
    return canonical(seq, message)


def test_the_golden_file_is_what_the_python_codec_encodes_and_covers_every_type() -> None:
    assert lines() == GOLDEN
    types = {int(expect.split()[1]) for _, _, expect in _entries() if expect != "bad"}
    assert types == {0x01, 0x02, 0x10, 0x20, 0x21, 0x30, 0x7F}
    assert sum(expect == "bad" for _, _, expect in _entries()) >= 20
    for name, frame, expect in _entries():
        assert _python(frame) == expect, name


def test_the_crc_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the document's check value, independent of the code


def test_c_decodes_what_python_encodes(c_golden: dict[str, tuple[str, str]]) -> None:
    assert set(c_golden) == {name for name, _, _ in _entries()}
    for name, _, expect in _entries():
        assert c_golden[name][0] == expect, name


def test_python_decodes_what_c_encodes(c_golden: dict[str, tuple[str, str]]) -> None:
    for name, frame, expect in _entries():
        if expect == "bad":
            continue
        encoded = c_golden[name][1]
        assert encoded == frame, name
        assert _python(encoded) == expect, name
