"""The serial frame codec: every message survives a round trip; any other bytes (random,
truncated, corrupted) give FrameError and nothing else; the splitter resynchronises, drops a
leading partial frame uncounted (F4) and an overlong one counted (F3); the sizes and the
bandwidth docs/serial-protocol.md states are the codec's."""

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
    LinkVersionError,
    SensorReport,
    Stop,
    VelocityCommand,
    asked_version,
    crc16,
    decode_frame,
    encode_body,
    encode_frame,
)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec = st.tuples(f32, f32, f32)
u16 = st.integers(0, 2**16 - 1)
u32 = st.integers(0, 2**32 - 1)

frames: st.SearchStrategy[Frame] = st.one_of(
    st.builds(Hello, version=st.integers(0, 255), dt_us=u32, heartbeat_ms=u16),
    st.builds(
        Capabilities,
        version=st.integers(0, 255),
        axes=st.integers(0, 7),
        watchdog_ms=u16,
        report_period_us=u32,
        loop_rate_hz=u16,
        max_speed=f32,
        encoder_resolution=f32,
        force_range=f32,
        force_unit=st.integers(0, 255),
        force_sign=st.integers(-128, 127),
        boot_id=u32,
    ),
    st.builds(SensorReport, mcu_time_us=u32, position=vec, force=vec, status=u16),
    st.builds(VelocityCommand, velocity=vec, duration_us=u32),
    st.builds(Stop, mode=st.integers(0, 255)),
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
        decode_frame(frame(bytes([2, 0x55, 0, 0])))
    with pytest.raises(FrameError, match="Heartbeat payload of 2 bytes"):
        decode_frame(frame(bytes([2, 0x30, 0, 0]) + b"\x01\x02"))
    with pytest.raises(FrameError, match="CRC mismatch"):
        decode_frame(frame(bytes([2, 0x30, 0, 0]) + b"\x00" * 4)[:-1] + b"\x07")


def test_any_hello_says_the_version_it_asks_for() -> None:
    v1_hello = encode_body(bytes([1, Hello.TYPE, 0, 0, 1]))  # a version-1 host's Hello
    with pytest.raises(LinkVersionError, match="link version 1, expected 2"):
        decode_frame(v1_hello[:-1])
    assert asked_version(v1_hello[:-1]) == 1
    assert asked_version(encode_body(bytes([9, Hello.TYPE, 0, 0, 9, 1, 2, 3]))[:-1]) == 9
    assert asked_version(encode_frame(Hello(), 0)[:-1]) == 2
    assert asked_version(encode_frame(Heartbeat(5), 0)[:-1]) is None
    assert asked_version(encode_body(bytes([2, Hello.TYPE, 0, 0]))[:-1]) is None  # no payload
    corrupted = bytearray(v1_hello[:-1])
    corrupted[-1] ^= 0x10
    assert asked_version(bytes(corrupted).replace(b"\x00", b"\x01")) is None


def test_a_leading_partial_frame_is_dropped_uncounted_and_an_overlong_one_counted() -> None:
    report = encode_frame(SensorReport(7, (0, 0, 0), (0, 0, 0), 1), 3)
    splitter = FrameSplitter(leading_partial=True)
    assert splitter.feed(report[5:] + report) == [report[:-1]]
    assert (splitter.partial, splitter.overflows) == (len(report) - 6, 0)
    overlong = bytes(range(1, 256)) * 2  # no delimiter in 510 bytes
    for chunk in (overlong[:300], overlong[300:] + DELIMITER + report):
        frames = splitter.feed(chunk)
    assert frames == [report[:-1]]
    assert splitter.overflows == 1
    assert FrameSplitter().feed(overlong + DELIMITER) == []


def test_the_documented_sizes_and_bandwidth() -> None:
    """docs/serial-protocol.md, section Bandwidth: a report and a command are 62 bytes on the
    wire, 17.9 % of 115 200 baud 8N1 at δt 30 ms and 72.9 % with 5 ms reports."""
    report = encode_frame(SensorReport(0, (1, 1, 1), (1, 1, 1), 1), 1)
    command = encode_frame(VelocityCommand((1, 1, 1), 30_000), 1)
    longest = encode_frame(ErrorReport(1, "é" * 200), 1)
    assert (len(report), len(command), len(longest)) == (38, 24, 209)
    bytes_per_second = 115_200 / 10  # 8N1: a start bit, 8 data bits and a stop bit
    at_dt = (len(report) + len(command)) / 0.03 / bytes_per_second
    fast = (len(report) / 0.005 + len(command) / 0.03) / bytes_per_second
    assert (round(100 * at_dt, 1), round(100 * fast, 1)) == (17.9, 72.9)
