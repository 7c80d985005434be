"""Run a loop inside a process: SIGTERM and SIGINT end it cleanly, and the Zenoh session is
closed on every exit path (a callback left declared would keep the process from exiting)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType


@contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[threading.Event]:
    """Call ``stop`` on SIGTERM or SIGINT while inside; the event says whether one came."""
    received = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        received.set()
        stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C (KeyboardInterrupt) while inside, so cleanup code runs."""
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
