"""Pseudo-terminals for emulated robots, each with a stable path (a symlink, as udev gives real
robots under /dev/serial/by-id), so an agent reconnects to the same path after a restart."""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path


class RobotPty:
    """One raw pty: the emulator keeps the master; agents open ``link``.

    The emulator also holds the slave open, so the pty stays up while an agent reconnects.
    """

    def __init__(self, link: Path) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self._slave)
        self.link = link
        temporary = link.with_name(f".{link.name}.new")
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        temporary.symlink_to(self.device)
        temporary.replace(link)

    def write(self, data: bytes) -> bool:
        """Write without blocking; False when the agent is not reading and the frame is lost
        (as a UART overrun would lose it)."""
        try:
            written = os.write(self.master, data)
        except BlockingIOError:
            return False
        return written == len(data)

    def read(self) -> bytes:
        """Whatever the agent sent, without blocking."""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        """Close both ends and remove the link if it still points here."""
        with contextlib.suppress(OSError):
            if os.readlink(self.link) == self.device:
                self.link.unlink()
        os.close(self.master)
        os.close(self._slave)
