"""Run a loop inside a process: SIGTERM and SIGINT end it cleanly, and the Zenoh session is
closed on every exit path (a callback left declared would keep the process from exiting).

A process that a launcher starts ends with the launcher, however the launcher dies (SIGKILL
too). The launcher holds the write end of one pipe (its lifeline) for its whole life and hands
the read end to each child (``lifeline_popen``), naming it in PARENT_FD. The child's
``end_with_parent`` watches it: the kernel closes the write end when the launcher dies, the read
gets EOF, and the child signals itself SIGTERM, so it ends by its own SIGTERM path (an agent
stops its robot, every command closes its Zenoh session); ``before_orphan_exit`` hooks run
first (the emulator lets its robots' watchdogs stop them). A pipe rather than Linux's
PR_SET_PDEATHSIG: that needs prctl in the child before it runs, through subprocess's
``preexec_fn``, which is unsafe in a parent whose Zenoh threads are running, and it fires when
the launching *thread* ends, not the process; the pipe needs neither and is plain POSIX.
A command started by a user has no PARENT_FD and behaves as before.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any, TextIO

from cohesive.protocols.errors import UserError

PARENT_FD = "COHESIVE_PARENT_FD"
"""Environment variable: the descriptor of the read end of the launcher's lifeline."""
READY_FD = "COHESIVE_READY_FD"
"""Environment variable: the descriptor of the write end of a pipe on which the launcher waits
for this process's ready line (``say_ready``)."""
SIGNAL_POLL = 0.2
"""Seconds between the main thread's looks for a signal's handler (``wait_on_main_thread``)."""
ORPHAN_GRACE = 1.5
"""Seconds a child whose launcher is gone gets to end by its SIGTERM path before it exits
without cleanup: the whole trial is gone within 2 s."""

_lifeline: tuple[int, int] | None = None
"""This process's (read end, write end), once it has started a child; never closed."""
_lifeline_lock = threading.Lock()
_orphan_hooks: list[Callable[[], object]] = []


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


def wait_on_main_thread(event: threading.Event) -> None:
    """Wait for ``event``, waking every SIGNAL_POLL s. A signal the kernel gives to another
    thread (one of Zenoh's, say) runs its Python handler only once the main thread wakes: a
    wait with no timeout would never see a Ctrl-C that landed there."""
    while not event.wait(SIGNAL_POLL):
        pass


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


def lifeline_popen(ready: int | None = None) -> dict[str, Any]:
    """Keyword arguments for ``subprocess.Popen``/``run`` that make the child end with this
    process (any thread may call it). The write end never leaves this process: its descriptors
    are not inheritable, and ``pass_fds`` passes only the read end. ``ready``: the write end of
    a pipe the child says its ready line on (``say_ready``); close it here once started."""
    global _lifeline
    with _lifeline_lock:
        if _lifeline is None:
            _lifeline = os.pipe()
        read_end = _lifeline[0]
    env = {**os.environ, PARENT_FD: str(read_end)}
    if ready is None:
        return {"pass_fds": (read_end,), "env": env}
    return {"pass_fds": (read_end, ready), "env": {**env, READY_FD: str(ready)}}


def say_ready(line: str, out: TextIO) -> None:
    """Print ``line`` on ``out``; for a process a launcher waits on (READY_FD set), also write
    it on that pipe and close it, so the launcher wakes at once instead of polling a log."""
    out.write(f"{line}\n")
    out.flush()
    value = os.environ.pop(READY_FD, None)
    if value is None:
        return
    with contextlib.suppress(ValueError, OSError):  # a launcher gone, or no such pipe
        fd = int(value)
        try:
            os.write(fd, f"{line}\n".encode())
        finally:
            os.close(fd)


@contextmanager
def before_orphan_exit(hook: Callable[[], object]) -> Iterator[None]:
    """While inside, a process whose launcher is gone calls ``hook`` on the lifeline's thread
    before it signals itself SIGTERM; the hook must return well within ORPHAN_GRACE [s]."""
    _orphan_hooks.append(hook)
    try:
        yield
    finally:
        _orphan_hooks.remove(hook)


def end_with_parent(name: str) -> None:
    """If a launcher started this process (PARENT_FD set), watch its lifeline from a daemon
    thread: at EOF say so on stderr, send the main thread SIGTERM and exit after ORPHAN_GRACE
    [s] at the latest. PARENT_FD is removed from the environment, so this process's own children
    do not inherit it. UserError when it names no pipe."""
    value = os.environ.pop(PARENT_FD, None)
    if value is None:
        return
    try:
        fd = int(value)
        is_pipe = stat.S_ISFIFO(os.fstat(fd).st_mode)
    except (ValueError, OSError):
        is_pipe = False
    if not is_pipe:
        raise UserError(f"{PARENT_FD}={value!r}: allowed is a launcher's pipe descriptor; unset it")
    threading.Thread(target=_watch, args=(fd, name), name="lifeline", daemon=True).start()


def _watch(fd: int, name: str) -> None:
    """Block until the lifeline's EOF (the launcher never writes to it), then end the process."""
    while os.read(fd, 1):
        pass
    print(f"{name}: its launcher is gone; stopping", file=sys.stderr, flush=True)
    give_up_after(ORPHAN_GRACE, name)
    for hook in list(_orphan_hooks):
        hook()
    main = threading.main_thread().ident
    assert main is not None  # the main thread has started: this thread was started from it
    signal.pthread_kill(main, signal.SIGTERM)
