"""The golden frames shared by the Python codec and the C firmware (firmware/tests/golden_frames
.txt): every frame type as ``cohesive.protocols.serial_link`` encodes it, and malformed frames
that every receiver must reject (F2, F3). ``python -m tests.firmware_golden`` prints the file.

One line per frame: ``name hex expectation``, the hex the COBS frame without its delimiter, the
expectation ``bad`` or ``ok TYPE SEQ FIELD…`` (integers in decimal, floats as ``%.9g``, an
Error's text as hex of its UTF-8 bytes, ``-`` when empty): the canonical form both sides print.
"""

from __future__ import annotations

import math
import struct

from cobs import cobs

from cohesive.protocols.serial_link import (
    Capabilities,
    ErrorReport,
    Frame,
    Heartbeat,
    Hello,
    SensorReport,
    Stop,
    VelocityCommand,
    crc16,
    encode_body,
    encode_frame,
)

PATH = "firmware/tests/golden_frames.txt"


def canonical(seq: int, message: Frame) -> str:
    """``ok TYPE SEQ FIELD…`` of a decoded frame, as firmware/tests/golden.c prints it."""
    if isinstance(message, ErrorReport):
        text = message.text.encode().hex() or "-"
        fields: list[object] = [message.code, text]
    elif isinstance(message, SensorReport | VelocityCommand):
        fields = list(message.pack_fields())
    elif isinstance(message, Capabilities):
        m = message
        fields = [m.version, m.axes, m.watchdog_ms, m.report_period_us, m.loop_rate_hz,
                  m.max_speed, m.encoder_resolution, m.force_range, m.force_unit, m.force_sign,
                  m.boot_id]  # fmt: skip
    elif isinstance(message, Hello):
        fields = [message.version, message.dt_us, message.heartbeat_ms]
    elif isinstance(message, Stop):
        fields = [message.mode]
    else:
        fields = [message.time_us]
    words = [f"{field:.9g}" if isinstance(field, float) else str(field) for field in fields]
    return " ".join(["ok", str(message.TYPE), str(seq), *words])


def _f32(value: float) -> float:
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


VALID: list[tuple[str, int, Frame]] = [
    ("hello", 0, Hello()),
    ("hello_other_values", 7, Hello(2, 10_000, 3)),
    (
        "capabilities",
        1,
        Capabilities(2, 7, 90, 5000, 1000, _f32(0.05), _f32(1e-4), 10.0, 0, 0, 0xDEADBEEF),
    ),
    (
        "capabilities_raw_negative",
        2,
        Capabilities(2, 1, 300, 25_000, 2000, _f32(0.2), _f32(2.5e-5), 65535.0, 1, -1, 1),
    ),
    (
        "report",
        3,
        SensorReport(
            123_456,
            (_f32(0.0123), _f32(-0.5), 0.0),
            (_f32(1.25), _f32(-0.031), _f32(9.99)),
            0b0100101,
        ),
    ),
    ("report_wrapped_time", 65535, SensorReport(0xFFFFFFFF, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0)),
    ("velocity", 4, VelocityCommand((_f32(0.01), _f32(-0.02), _f32(0.0035)), 30_000)),
    ("velocity_zero_duration", 5, VelocityCommand((0.0, 0.0, 0.0), 0)),
    ("velocity_nan", 6, VelocityCommand((math.nan, 0.0, 0.0), 30_000)),
    ("velocity_infinite", 8, VelocityCommand((0.0, -math.inf, 0.0), 1)),
    ("stop_hold", 9, Stop(0)),
    ("stop_emergency", 10, Stop(1)),
    ("stop_other_mode", 11, Stop(0xA5)),
    ("heartbeat", 12, Heartbeat(4_000_000_000)),
    ("error_empty", 13, ErrorReport(5, "")),
    ("error_text", 14, ErrorReport(2, "speaks 2")),
    ("error_utf8", 15, ErrorReport(4, "load cell δt ±10 N")),
    ("error_longest", 16, ErrorReport(1, "x" * 200)),
    ("zeros_everywhere", 0, Heartbeat(0)),
    ("long_zero_run", 256, SensorReport(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0)),
]


def _body(version: int, kind: int, seq: int, payload: bytes) -> bytes:
    return struct.pack("<BBH", version, kind, seq) + payload


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<H", crc16(body))


def _malformed() -> list[tuple[str, bytes]]:
    """(name, COBS frame without delimiter) of frames every receiver must reject."""
    hello = encode_frame(Hello(), 0)[:-1]
    raw = cobs.decode(hello)
    swapped = raw[:-2] + raw[-2:][::-1]
    flipped = bytearray(raw)
    flipped[5] ^= 0x10
    frames = [
        ("bad_cobs_code_past_end", bytes([0xFE]) + hello[1:]),
        ("bad_cobs_truncated", hello[:-3]),
        ("crc_mismatch", cobs.encode(bytes(flipped))),
        ("crc_high_byte_first", cobs.encode(swapped)),
        ("unknown_type", encode_body(_body(2, 0x55, 0, b"\x01\x02"))[:-1]),
        ("other_header_version", encode_body(_body(1, 0x30, 0, b"\x00" * 4))[:-1]),
        ("shorter_than_header_and_crc", cobs.encode(b"\x02\x30\x00")),
        ("header_without_crc", cobs.encode(b"\x02\x30\x00\x00")),
        ("error_without_code", encode_body(_body(2, 0x7F, 0, b""))[:-1]),
        ("error_text_201", encode_body(_body(2, 0x7F, 0, b"\x01" + b"y" * 201))[:-1]),
        ("longer_than_256", cobs.encode(_with_crc(_body(2, 0x7F, 0, b"\x01" + b"z" * 251)))),
    ]
    sizes = {Hello: 7, Capabilities: 28, SensorReport: 30, VelocityCommand: 16, Stop: 1,
             Heartbeat: 4}  # fmt: skip
    for kind, size in sizes.items():
        name = kind.__name__.lower()
        for delta in (-1, 1):
            payload = bytes(range(1, size + delta + 1))
            frames.append((f"{name}_payload_{size + delta}", encode_body(
                _body(2, kind.TYPE, 0, payload))[:-1]))  # fmt: skip
    return frames


def lines() -> list[str]:
    """The golden file's lines."""
    out = [f"{name} {encode_frame(m, seq)[:-1].hex()} {canonical(seq, m)}" for name, seq, m in
           VALID]  # fmt: skip
    out += [f"{name} {frame.hex()} bad" for name, frame in _malformed()]
    return out


if __name__ == "__main__":
    print("\n".join(lines()))
