"""A faulty serial line for tests: a relay between an emulated robot's port and a new pty that
the agent opens, which can pass bytes, sprinkle garbage between frames, truncate every frame, or
go silent, and which logs the frames the host sends with their arrival times."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from pathlib import Path

from cohesive.protocols.serial_link import DELIMITER, Frame, FrameError, FrameSplitter, decode_frame


class FaultyLine:
    """Relays ``upstream`` (a robot's port) to ``link`` (the agent's port) on its own thread.

    ``mode`` is "pass", "garbage" (random bytes between frames), "truncate" (every frame from
    the robot loses its last bytes) or "silent" (nothing from the robot reaches the host).
    """

    def __init__(self, upstream: Path, link: Path) -> None:
        self.mode = "pass"
        self.sent: list[tuple[float, Frame]] = []
        """Frames from the host, with their monotonic arrival times."""
        self.last_valid = 0.0
        """When the last intact frame from the robot went to the host (monotonic)."""
        self._robot = os.open(upstream, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self._robot)
        self._host, self._slave = os.openpty()
        tty.setraw(self._slave)
        link.symlink_to(os.ttyname(self._slave))
        self._link = link
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _from_robot(self, data: bytes, splitter: FrameSplitter) -> bytes:
        if self.mode == "silent":
            return b""
        out = b""
        for frame in splitter.feed(data):
            if self.mode == "truncate":
                out += frame[: len(frame) // 2] + DELIMITER
                continue
            if self.mode == "garbage":
                out += os.urandom(7).replace(DELIMITER, b"\x01") + DELIMITER
            out += frame + DELIMITER
            self.last_valid = time.monotonic()
        return out

    def _run(self) -> None:
        robot_frames = FrameSplitter()
        host_frames = FrameSplitter()
        while not self._stop.is_set():
            readable, _, _ = select.select([self._robot, self._host], [], [], 0.05)
            if self._robot in readable:
                with contextlib.suppress(OSError):
                    os.write(self._host, self._from_robot(os.read(self._robot, 4096), robot_frames))
            if self._host in readable:
                data = os.read(self._host, 4096)
                now = time.monotonic()
                for frame in host_frames.feed(data):
                    with contextlib.suppress(FrameError):
                        self.sent.append((now, decode_frame(frame)[1]))
                os.write(self._robot, data)

    def close(self) -> None:
        """Stop relaying and close both ends."""
        self._stop.set()
        self._thread.join()
        for fd in (self._robot, self._host, self._slave):
            os.close(fd)
        self._link.unlink()
