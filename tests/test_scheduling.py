"""--realtime-priority (or its former name --rt-priority): an agent runs its loop and Zenoh's
threads under SCHED_FIFO at the priority given, with its memory locked; a thread started under
``rt_priority_for_new_threads`` keeps it while its starter gets its own policy back;
out-of-range or refused priorities, and a refused memory lock, are one-line errors (exit code 2).
The tests read the policies and the locked memory from the kernel (``/proc/PID/task/TID/stat``,
``/proc/PID/status``, ``sched_getscheduler``), not from the code under test. CI runs as root,
which may use SCHED_FIFO and lock memory; the refusals come from an agent started without root's
capabilities (setpriv), which the kernel checks for both."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from cohesive.agent.scheduling import apply_rt_priority, rt_priority_for_new_threads
from cohesive.protocols.errors import UserError
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import RT_PRIORITY, free_endpoint

PAPER = "scenarios/paper.toml"
TIMEOUT = 30.0


def _thread_policies(pid: int) -> dict[str, set[int]]:
    """Each thread name of process ``pid`` → the kernel's scheduling policies of its threads
    (field 41 of /proc/PID/task/TID/stat: 0 normal, 1 SCHED_FIFO)."""
    found: dict[str, set[int]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        name = (task / "comm").read_text().strip()
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        found.setdefault(name, set()).add(int(fields[41 - 3]))  # fields after "pid (comm)"
    return found


def _status_kib(pid: int, field: str) -> int:
    """A ``kB`` field of /proc/PID/status (VmRSS, VmLck, …) [KiB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1])
    raise AssertionError(f"no {field} in /proc/{pid}/status")


@pytest.mark.parametrize("flag", ["--realtime-priority", "--rt-priority"])
def test_an_agent_runs_its_loop_and_zenoh_under_sched_fifo_with_its_memory_locked(
    flag: str,
) -> None:
    endpoint = free_endpoint()
    with open_session(NetworkOptions(listen=(endpoint,)), "router"):
        agent = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "agent", PAPER, "--robot", "r1", "--connect",
             endpoint, flag, str(RT_PRIORITY)],
            stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            assert agent.stderr is not None
            banner = agent.stderr.readline()
            assert "waiting for a start command" in banner, banner
            assert os.sched_getscheduler(agent.pid) == os.SCHED_FIFO
            assert os.sched_getparam(agent.pid).sched_priority == RT_PRIORITY
            policies = _thread_policies(agent.pid)
            zenoh_threads = {name for name in policies if name.split("-")[0] in {"rx", "tx", "net"}}
            assert zenoh_threads, policies
            for name in zenoh_threads:
                assert policies[name] == {os.SCHED_FIFO}, (name, policies)
            locked, resident = _status_kib(agent.pid, "VmLck"), _status_kib(agent.pid, "VmRSS")
            assert locked >= resident, (locked, resident)
        finally:
            agent.terminate()
            agent.wait(TIMEOUT)


def test_threads_started_inside_keep_the_policy_and_the_starter_gets_its_own_back() -> None:
    before = os.sched_getscheduler(0)
    seen: list[tuple[int, int]] = []

    def record() -> None:
        seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    with rt_priority_for_new_threads(RT_PRIORITY):
        inside = os.sched_getscheduler(0)
        worker = threading.Thread(target=record)
        worker.start()
    worker.join(TIMEOUT)
    after = os.sched_getscheduler(0)
    late = threading.Thread(target=record)
    late.start()
    late.join(TIMEOUT)
    assert inside == os.SCHED_FIFO
    assert seen == [(os.SCHED_FIFO, RT_PRIORITY), (before, 0)]
    assert after == before


@pytest.mark.parametrize(("flag", "priority"), [("--realtime-priority", 0),
    ("--realtime-priority", 100), ("--rt-priority", -5)])  # fmt: skip
def test_a_priority_out_of_range_is_one_line_with_exit_code_2(flag: str, priority: int) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "agent", PAPER, "--robot", "r1", flag,
         str(priority)],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f"cohesive agent: error: --realtime-priority: {priority} is out of range; use 1–99"
    ]


@pytest.mark.parametrize(
    ("capabilities", "error"),
    [
        ("-all", "not permitted to use SCHED_FIFO; run as root, grant CAP_SYS_NICE or raise "
         f"RLIMIT_RTPRIO to {RT_PRIORITY} (systemd: LimitRTPRIO={RT_PRIORITY})"),
        ("-all,+sys_nice", "not permitted to lock memory (Cannot allocate memory); run as root, "
         "grant CAP_IPC_LOCK or raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity)"),
    ],
)  # fmt: skip
def test_an_agent_without_the_privilege_says_so_in_one_line(capabilities: str, error: str) -> None:
    """Root without CAP_SYS_NICE may not use SCHED_FIFO beyond RLIMIT_RTPRIO (0 here), and
    without CAP_IPC_LOCK may not lock more than RLIMIT_MEMLOCK (8 MiB here; an agent maps far
    more)."""
    done = subprocess.run(
        ["prlimit", "--rtprio=0", f"--memlock={8 << 20}", "setpriv",
         f"--bounding-set={capabilities}", "--inh-caps=-all", sys.executable, "-m",
         "cohesive.cli", "agent", PAPER, "--robot", "r1", "--realtime-priority",
         str(RT_PRIORITY), "--connect", free_endpoint()],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    assert (done.returncode, done.stderr.splitlines()) == (
        2,
        [f"cohesive agent: error: --realtime-priority: {error}"],
    )


def test_a_refused_priority_says_what_would_permit_it(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(UserError) as refused:
        apply_rt_priority(20)
    assert str(refused.value) == (
        "--realtime-priority: not permitted to use SCHED_FIFO; run as root, grant CAP_SYS_NICE or "
        "raise RLIMIT_RTPRIO to 20 (systemd: LimitRTPRIO=20)"
    )


def test_no_priority_leaves_the_scheduler_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    def forbidden(*args: object) -> None:
        raise AssertionError("sched_setscheduler called")

    monkeypatch.setattr(os, "sched_setscheduler", forbidden)
    apply_rt_priority(None)
    with rt_priority_for_new_threads(None):
        pass
