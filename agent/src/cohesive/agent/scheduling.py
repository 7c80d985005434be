"""Real-time scheduling of a control process: SCHED_FIFO at a chosen priority, so that ordinary
processes on a loaded computer cannot hold up its loop by tens of milliseconds, and, for an
agent, its memory locked in RAM, so that no page of the loop waits on swap.

Linux only. SCHED_FIFO needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at least the priority (a
systemd service: ``LimitRTPRIO=``; a shell: ``ulimit -r``); locking memory needs root,
CAP_IPC_LOCK or an RLIMIT_MEMLOCK above the process's size (``LimitMEMLOCK=infinity``). The
policy is set on the calling thread and inherited by every thread it starts later (Zenoh's, the
serial reader's), so it is applied first, before any session opens. Processes started from a
thread under it inherit it too; a locked memory is not inherited.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
from collections.abc import Iterator

from cohesive.protocols.errors import UserError

FLAG = "--realtime-priority"
ALIAS = "--rt-priority"
"""The flag's former name, still accepted."""
LOWEST = 1
HIGHEST = 99
"""SCHED_FIFO's priorities on Linux."""
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
"""mlockall(2)'s flags, the same on every Linux architecture. MCL_ONFAULT (Linux 4.4) locks each
page when first touched instead of faulting in every mapping at once, which would grow an
agent's resident memory from some 50 MB to 195 MB (its threads' stacks, malloc's arenas)."""


def add_rt_priority_argument(parser: argparse.ArgumentParser) -> None:
    """``--realtime-priority N`` (or ``--rt-priority N``), as ``args.rt_priority``, on a
    command that runs a real-time loop or starts some."""
    parser.add_argument(
        FLAG,
        ALIAS,
        dest="rt_priority",
        type=int,
        metavar="N",
        help=f"run the control loops under SCHED_FIFO at priority N ({LOWEST}–{HIGHEST}; needs "
        "root or CAP_SYS_NICE) so that other processes cannot delay them (default: the normal "
        "scheduler); an agent also locks its memory in RAM (needs root or CAP_IPC_LOCK)",
    )


def apply_rt_priority(priority: int | None, lock_memory: bool = False) -> None:
    """Put the calling thread, and the threads it starts from now on, under SCHED_FIFO at
    ``priority``, and with ``lock_memory`` lock the process's memory, now and to come, in RAM;
    nothing for None. UserError when out of range or not permitted."""
    if priority is None:
        return
    if not LOWEST <= priority <= HIGHEST:
        raise UserError(f"{FLAG}: {priority} is out of range; use {LOWEST}–{HIGHEST}")
    if not hasattr(os, "sched_setscheduler"):
        raise UserError(f"{FLAG}: SCHED_FIFO needs Linux")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise UserError(
            f"{FLAG}: not permitted to use SCHED_FIFO; run as root, grant CAP_SYS_NICE or raise "
            f"RLIMIT_RTPRIO to {priority} (systemd: LimitRTPRIO={priority})"
        ) from None
    if lock_memory:
        _lock_all_memory()


def _lock_all_memory() -> None:
    """Keep every page of this process in RAM once touched, those mapped later too (mlockall
    through libc); UserError when refused."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        error = ctypes.get_errno()
        raise UserError(
            f"{FLAG}: not permitted to lock memory ({os.strerror(error)}); run as root, grant "
            "CAP_IPC_LOCK or raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity)"
        )


@contextlib.contextmanager
def rt_priority_for_new_threads(priority: int | None) -> Iterator[None]:
    """Inside, the calling thread runs under ``apply_rt_priority``; on the way out it gets its
    own policy back, while the threads it started inside keep SCHED_FIFO. For a process that
    routes a trial's traffic (Zenoh's threads start with its session) but must not pass the
    policy on to the processes it starts later."""
    if priority is None:
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    apply_rt_priority(priority)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def rt_priority_argv(priority: int | None) -> list[str]:
    """The flag for a child process that is to run under the same priority."""
    return [] if priority is None else [FLAG, str(priority)]
