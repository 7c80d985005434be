"""The reference firmware in C (firmware/ of the repository), run in the loop by the emulator in
place of the Python model ``cohesive.twin.emulation.firmware``: the same robot, the same
interface, but its frames, velocity loop, watchdog and reports come from the compiled code a
board runs. Loaded with ctypes from the library ``native_build`` makes.

The C core keeps one microsecond clock from its power-up, for its receipts, ramps, watchdog and
report stamps. Here it is the physics time since this MCU powered up plus the stalls the
emulator skipped since then (``skip``): like a real MCU's, and like the Python model's report
stamps, it counts through a stall of the emulator's process, so that a stall looks to the host
like a link that went quiet, not like a clock that stopped. (The Python model runs its ramps and
watchdog on physics time, which skips the stall.) Its loop runs in ``control``, once per physics
step, before the step, with the encoder at the step's start and the reference at its end. One
thread calls it.
"""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np

from cohesive.protocols.errors import UserError
from cohesive.protocols.hardware import FirmwareVariant, Hardware
from cohesive.protocols.serial_link import LINK_VERSION, ForceUnit
from cohesive.twin.emulation.firmware import axis_mask
from cohesive.twin.emulation.native_build import library
from cohesive.twin.emulation.physics import Array, RigPhysics

OUT_CAPACITY = 1 << 16
"""Bytes of replies one call can return [bytes]: every Hello in a full pty read answered."""


class Config(ctypes.Structure):
    """``cfw_config`` of firmware/cohesive_fw.h."""

    _fields_ = [
        ("axes", ctypes.c_uint8),
        ("loop_rate_hz", ctypes.c_uint16),
        ("report_period_us", ctypes.c_uint32),
        ("watchdog_us", ctypes.c_uint32),
        ("kp", ctypes.c_float),
        ("ki", ctypes.c_float),
        ("kff", ctypes.c_float),
        ("velocity_filter", ctypes.c_float),
        ("max_speed", ctypes.c_float),
        ("encoder_resolution", ctypes.c_float),
        ("force_range", ctypes.c_float),
        ("force_unit", ctypes.c_uint8),
        ("force_sign", ctypes.c_int8),
        ("boot_id", ctypes.c_uint32),
    ]


class Out(ctypes.Structure):
    """``cfw_out``: where the core writes the frames it sends."""

    _fields_ = [
        ("buf", ctypes.POINTER(ctypes.c_uint8)),
        ("cap", ctypes.c_size_t),
        ("len", ctypes.c_size_t),
        ("lost", ctypes.c_uint32),
    ]


class View(ctypes.Structure):
    """``cfw_view`` of firmware/cohesive_sil.c: the counters the emulator shows."""

    _fields_ = [
        ("fed_at", ctypes.c_uint32),
        ("first_command_at", ctypes.c_uint32),
        ("bad_frames", ctypes.c_uint32),
        ("refused", ctypes.c_uint32),
        ("commands", ctypes.c_uint32),
        ("stops", ctypes.c_uint32),
        ("tripped", ctypes.c_uint8),
        ("commanded", ctypes.c_uint8),
        ("estop", ctypes.c_uint8),
    ]


Vec3i = ctypes.c_int32 * 3
Vec3f = ctypes.c_float * 3


@cache
def load() -> ctypes.CDLL:
    """The shared library, built on first use, with its functions' signatures."""
    lib = ctypes.CDLL(str(library()))
    p, u32, size = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_size_t
    out = ctypes.POINTER(Out)
    signatures: dict[str, tuple[object, list[object]]] = {
        "cfw_size": (size, []),
        "cfw_init": (None, [p, ctypes.POINTER(Config), u32, Vec3i]),
        "cfw_receive": (None, [p, ctypes.c_char_p, size, u32, out]),
        "cfw_tick": (None, [p, u32, Vec3i, Vec3f, out]),
        "cfw_control": (None, [p, u32, Vec3i, Vec3f]),
        "cfw_view_of": (None, [p, ctypes.POINTER(View)]),
    }
    for name, (result, arguments) in signatures.items():
        function = getattr(lib, name)
        function.restype = result
        function.argtypes = arguments
    return lib


class NativeFirmware:
    """Robot ``index`` of ``physics`` running the C firmware, powered up where the robot is now;
    the arguments are the Python model's (``Firmware``). The C core speaks link version 2 only
    (``UserError`` for a rig's variant of another one)."""

    def __init__(
        self,
        index: int,
        physics: RigPhysics,
        sensor_gain: float,
        variant: FirmwareVariant | None = None,
        boot_id: int = 1,
    ) -> None:
        variant = variant or FirmwareVariant()
        if variant.link_version != LINK_VERSION:
            raise UserError(
                f"[firmware] link_version = {variant.link_version}: the C firmware speaks "
                f"version {LINK_VERSION} only; use --firmware python for that variant"
            )
        self._lib = load()
        self.index = index
        self.physics = physics
        hw: Hardware = physics.hardware
        self.sensor_gain = sensor_gain
        self.boot_id = boot_id
        self._born = physics.time
        """Physics time of this power-up [s]: the core's clock counts from it."""
        self._resolution = hw.encoder_resolution
        unit = ForceUnit.NEWTON if sensor_gain == 1.0 else ForceUnit.RAW
        self._config = Config(
            axes=axis_mask(variant.axes),
            loop_rate_hz=round(hw.loop_rate),
            report_period_us=round(hw.report_period * 1e6),
            watchdog_us=round(hw.watchdog * 1e6),
            kp=hw.kp,
            ki=hw.ki,
            kff=hw.kff,
            velocity_filter=hw.velocity_filter,
            max_speed=hw.max_speed,
            encoder_resolution=hw.encoder_resolution,
            force_range=hw.force_range / abs(sensor_gain),
            force_unit=unit,
            force_sign=0,
            boot_id=boot_id,
        )
        self._state = ctypes.create_string_buffer(self._lib.cfw_size())
        self._buffer = (ctypes.c_uint8 * OUT_CAPACITY)()
        self._out = Out(ctypes.cast(self._buffer, ctypes.POINTER(ctypes.c_uint8)), OUT_CAPACITY)
        self._counts = Vec3i()
        self._force = Vec3f()
        self._drive = Vec3f()
        self._view = View()
        self._set_counts(physics.encoder()[index])
        self._lib.cfw_init(self._state, ctypes.byref(self._config), 0, self._counts)

    def skip(self, seconds: float) -> None:
        """The emulator skipped ``seconds`` of physics after a stall: the clock counts them."""
        self._born -= seconds

    def _clock(self, time: float) -> int:
        """The core's clock at physics ``time`` [µs, wrapping at 2³²]."""
        return round((time - self._born) * 1e6) & 0xFFFFFFFF

    def _set_counts(self, encoder: Array) -> None:
        for axis in range(3):
            self._counts[axis] = round(float(encoder[axis]) / self._resolution)

    def _sent(self) -> bytes:
        data = ctypes.string_at(self._buffer, self._out.len)
        self._out.len = 0
        return data

    def receive(self, data: bytes, time: float) -> bytes:
        """Handle bytes from the host that arrived at physics ``time`` [s]; returns replies."""
        self._lib.cfw_receive(self._state, data, len(data), self._clock(time), self._out)
        return self._sent()

    def tick(self, time: float, clock_us: int, encoder: Array, load_cell: Array) -> bytes:
        """Once per loop step, after the physics at ``time`` [s]: the watchdog, and a report
        when one is due, stamped with the core's own clock (``clock_us`` is the Python model's
        and unused). ``encoder`` and ``load_cell`` are this robot's readings [m, N]."""
        self._set_counts(encoder)
        for axis in range(3):
            self._force[axis] = float(load_cell[axis]) / self.sensor_gain
        self._lib.cfw_tick(self._state, self._clock(time), self._counts, self._force, self._out)
        return self._sent()

    def control(self, end: float, encoder: Array) -> Array:
        """The motor drive [m/s] for the physics step ending at ``end`` [s], from this robot's
        ``encoder`` [m] at its start."""
        self._set_counts(encoder)
        self._lib.cfw_control(self._state, self._clock(end), self._counts, self._drive)
        return np.array(self._drive[:], dtype=np.float64)

    def _read(self) -> View:
        self._lib.cfw_view_of(self._state, ctypes.byref(self._view))
        return self._view

    @property
    def watchdog_tripped(self) -> bool:
        """Whether the watchdog is unarmed and the robot holds."""
        return bool(self._read().tripped)

    @property
    def fed_at(self) -> float:
        """When a command or heartbeat last fed the watchdog [s; physics time]."""
        return self._since_born(self._read().fed_at)

    @property
    def first_command_at(self) -> float | None:
        """When the first command was executed [s; physics time]."""
        view = self._read()
        return self._since_born(view.first_command_at) if view.commanded else None

    @property
    def bad_frames(self) -> int:
        """Frames dropped for bad COBS, CRC, version, type, length or size."""
        return int(self._read().bad_frames)

    @property
    def commands(self) -> int:
        """Velocity commands executed."""
        return int(self._read().commands)

    @property
    def refused(self) -> int:
        """Velocity commands refused (V4, V7)."""
        return int(self._read().refused)

    @property
    def stops(self) -> int:
        """Stop frames received."""
        return int(self._read().stops)

    def _since_born(self, clock_us: int) -> float:
        """Physics time [s] of a core clock reading within 2³¹ µs of now."""
        now = self._clock(self.physics.time)
        back = (now - clock_us) & 0xFFFFFFFF
        return self.physics.time - (back if back < 1 << 31 else back - (1 << 32)) * 1e-6
