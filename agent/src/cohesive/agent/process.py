"""Run a loop inside a process: SIGTERM and SIGINT end it cleanly, and the Zenoh session is
closed on every exit path (a callback left declared would keep the process from exiting)."""

from __future__ import annotations

import os
import signal
import sys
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


def give_up_after(limit: float, name: str) -> threading.Timer:
    """Start a watch on a shutdown: if the process is still here ``limit`` [s] later (a Zenoh
    session that waits for a frozen peer, a server that waits for a client), it says so on
    stderr and exits with code 1 instead of hanging. ``cancel`` the timer once done."""

    def exit_now() -> None:
        print(f"{name}: shutting down took over {limit:g} s; exiting", file=sys.stderr, flush=True)
        os._exit(1)

    timer = threading.Timer(limit, exit_now)
    timer.daemon = True
    timer.start()
    return timer
