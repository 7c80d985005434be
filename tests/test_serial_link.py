"""The serial frame codec: every message survives a round trip; any other bytes (random,
truncated, corrupted) give FrameError and nothing else; the splitter resynchronises."""

from __future__ import annotations

import contextlib
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohesive.protocols.serial_link import (
    DELIMITER,
    Capabilities,
    ErrorReport,
    Frame,
    FrameError,
    FrameSplitter,
    Heartbeat,
    Hello,
    SensorReport,
    Stop,
    VelocityCommand,
    crc16,
    decode_frame,
    encode_frame,
)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec = st.tuples(f32, f32, f32)
u16 = st.integers(0, 2**16 - 1)
u32 = st.integers(0, 2**32 - 1)

frames: st.SearchStrategy[Frame] = st.one_of(
    st.builds(Hello, version=st.integers(0, 255)),
    st.builds(
        Capabilities,
        version=st.integers(0, 255),
        axes=st.integers(1, 3),
        watchdog_ms=u16,
        max_speed=f32,
        force_range=f32,
    ),
    st.builds(SensorReport, mcu_time_us=u32, position=vec, force=vec, status=u16),
    st.builds(VelocityCommand, velocity=vec, duration_us=u32),
    st.builds(Stop, emergency=st.booleans()),
    st.builds(Heartbeat, time_us=u32),
    st.builds(ErrorReport, code=st.integers(0, 255), text=st.text(max_size=60)),
)


def test_crc_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the standard check value


@settings(max_examples=500)
@given(message=frames, seq=u16)
def test_round_trip(message: Frame, seq: int) -> None:
    frame = encode_frame(message, seq)
    assert frame.endswith(DELIMITER)
    assert DELIMITER not in frame[:-1]
    assert decode_frame(frame[:-1]) == (seq, message)


@settings(max_examples=2000)
@given(data=st.binary(max_size=400))
def test_random_bytes_raise_only_frame_error(data: bytes) -> None:
    with contextlib.suppress(FrameError):
        decode_frame(data)


@settings(max_examples=500)
@given(message=frames, seq=u16, data=st.data())
def test_truncated_or_flipped_frames_are_rejected(
    message: Frame, seq: int, data: st.DataObject
) -> None:
    frame = encode_frame(message, seq)[:-1]
    cut = data.draw(st.integers(0, len(frame) - 1), label="cut")
    with pytest.raises(FrameError):
        decode_frame(frame[:cut])
    position = data.draw(st.integers(0, len(frame) - 1), label="flip at")
    bit = data.draw(st.integers(0, 7), label="bit")
    flipped = bytearray(frame)
    flipped[position] ^= 1 << bit
    if 0 in flipped:
        return  # a flip to 0x00 is a delimiter: the splitter cuts there instead
    with pytest.raises(FrameError):
        decode_frame(bytes(flipped))


@given(messages=st.lists(frames, min_size=1, max_size=20), garbage=st.binary(max_size=50),
       chunk=st.integers(1, 64))  # fmt: skip
def test_splitter_recovers_every_frame_after_garbage(
    messages: list[Frame], garbage: bytes, chunk: int
) -> None:
    stream = garbage + DELIMITER + b"".join(encode_frame(m, k) for k, m in enumerate(messages))
    splitter = FrameSplitter()
    decoded: list[Frame] = []
    bad = 0
    for start in range(0, len(stream), chunk):
        for frame in splitter.feed(stream[start : start + chunk]):
            try:
                decoded.append(decode_frame(frame)[1])
            except FrameError:
                bad += 1
    assert decoded[-len(messages) :] == messages
    assert bad <= garbage.count(DELIMITER) + 1  # each piece of garbage is one bad frame at most


def test_wrong_version_unknown_type_and_bad_length_are_named() -> None:
    from cobs import cobs

    def frame(body: bytes) -> bytes:
        return bytes(cobs.encode(body + struct.pack("<H", crc16(body))))

    with pytest.raises(FrameError, match="link version 9"):
        decode_frame(frame(bytes([9, 0x30, 0, 0]) + b"\x00\x00\x00\x00"))
    with pytest.raises(FrameError, match="unknown frame type 0x55"):
        decode_frame(frame(bytes([1, 0x55, 0, 0])))
    with pytest.raises(FrameError, match="Heartbeat payload of 2 bytes"):
        decode_frame(frame(bytes([1, 0x30, 0, 0]) + b"\x01\x02"))
    with pytest.raises(FrameError, match="CRC mismatch"):
        decode_frame(frame(bytes([1, 0x30, 0, 0]) + b"\x00" * 4)[:-1] + b"\x07")
