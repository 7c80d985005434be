"""Telling systemd how a resident agent is doing: the sd_notify protocol, spoken directly.

A service of ``Type=notify`` is started once it says ``READY=1``; with ``WatchdogSec`` it is
killed and restarted (``Restart=on-failure``) unless it says ``WATCHDOG=1`` at least that often.
Each message is one datagram of ``KEY=VALUE`` lines to the unix socket named by
``$NOTIFY_SOCKET`` (a name starting with ``@`` is in the abstract namespace). systemd sets
``$WATCHDOG_USEC`` [µs] to WatchdogSec, and ``$WATCHDOG_PID`` to the process it expects the
pings from. See sd_notify(3) and sd_watchdog_enabled(3).

The control loop calls ``beat`` on every update; the notifier sends ``WATCHDOG=1`` only when one
is due, every quarter of WatchdogSec (twice as often as sd_watchdog_enabled(3) asks, so a loop
that updates every δt, or waits up to 0.1 s in lockstep, still pings within half of it). So a
hung loop stops the pings, and systemd notices within WatchdogSec. Outside systemd (no
``$NOTIFY_SOCKET``) every method does nothing. ``RecordingNotifier`` is the test double.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Callable, Mapping

BEATS_PER_WATCHDOG = 4
"""``WATCHDOG=1`` goes out every WatchdogSec / this."""


class Notifier:
    """Sends sd_notify messages through ``send`` (None: nowhere), and rate-limits the watchdog's
    pings to one per ``interval`` [s] (None: no watchdog) on ``clock`` [s, monotonic].

    Threads: ``beat`` is for one thread at a time, the control loop's; ``ready``, ``status``
    and ``stopping`` may be called from any thread (each is one datagram, sent whole).
    """

    def __init__(
        self,
        send: Callable[[bytes], None] | None = None,
        interval: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._send = send
        self.interval = interval if send is not None else None
        """Seconds between watchdog pings, or None when there is no watchdog to ping."""
        self._clock = clock
        self._due = -float("inf")

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ) -> Notifier:
        """The notifier systemd's variables in ``environ`` ask for; one that does nothing
        outside a notify service."""
        address = environ.get("NOTIFY_SOCKET", "")
        if not address.startswith(("/", "@")):
            return cls()
        target = "\0" + address[1:] if address.startswith("@") else address
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

        def send(message: bytes) -> None:
            with contextlib.suppress(OSError):  # systemd gone or its queue full: carry on
                sock.sendto(message, target)

        return cls(send, watchdog_interval(environ))

    def ready(self, status: str = "") -> None:
        """Start-up is over: the session is open and the driver connected."""
        self._notify("READY=1", status)

    def beat(self) -> None:
        """The control loop is alive; sends ``WATCHDOG=1`` when one is due, else nothing."""
        if self.interval is None:
            return
        now = self._clock()
        if now < self._due:
            return
        self._due = now + self.interval
        self._notify("WATCHDOG=1")

    def status(self, text: str) -> None:
        """One line for ``systemctl status``."""
        self._notify(f"STATUS={text}")

    def stopping(self, status: str = "") -> None:
        """The service is on its way out."""
        self._notify("STOPPING=1", status)

    def _notify(self, line: str, status: str = "") -> None:
        if self._send is None:
            return
        text = f"{line}\nSTATUS={status}" if status else line
        self._send(text.encode())


def watchdog_interval(environ: Mapping[str, str]) -> float | None:
    """Seconds between pings for the watchdog in ``environ``, or None when there is none (no
    ``$WATCHDOG_USEC``, or ``$WATCHDOG_PID`` names another process)."""
    usec = environ.get("WATCHDOG_USEC", "")
    pid = environ.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0 or (pid and pid != str(os.getpid())):
        return None
    return int(usec) / 1e6 / BEATS_PER_WATCHDOG


class RecordingNotifier(Notifier):
    """A notifier that keeps the messages it would send (``sent``, in order), for tests; the
    watchdog's pings are rate-limited to ``interval`` [s] on ``clock`` as in a service."""

    def __init__(
        self, interval: float | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.sent: list[str] = []
        super().__init__(lambda message: self.sent.append(message.decode()), interval, clock)
