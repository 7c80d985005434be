"""Samples the recorder loses on a faulty link: numbered publishers and a gap counter (A, the
scheme the project used before) against zenoh.ext's advanced publisher and subscriber (B, the
project's ``cohesive.protocols.sequence``), and what each costs the robot.

A router and a recorder session (a client of it, as ``cohesive record`` is) run in this
process. Three publisher child processes stand for the robots: each is a client, as an agent
is, that reaches the router through a fault-injecting TCP relay (this process, loopback), and
publishes ``--robots`` RobotState payloads at ``--rate`` from one session, congestion control
DROP, as ``agent/transport.py`` does. The children differ only in their publishers:

- *plain*: ``session.declare_publisher``, the baseline of the robot-side cost;
- *A*: ``CountingPublisher`` (a u64 attachment), recorded with ``GapCounter``;
- *B*: ``declare_sequenced_publisher`` (an advanced publisher) with a cache of ``--cache``
  samples per key, sample-miss detection with a ``HEARTBEAT`` heartbeat and publisher
  detection; recorded by ``declare_recovering_subscriber`` (history of late publishers,
  heartbeat recovery), as ``cohesive record`` is. Every session has timestamping on. A plain
  subscriber on the same keys in the same session tells which of B's samples came live and
  which were recovered from the cache.

Every subscriber's callback only stamps the receipt time and queues the sample, as the
recorder's does. All three children see the same faults at the same moments (``FAULTS``): a
*cut* resets every connection through the relay and refuses new ones for a while; a *stall*
neither reads nor accepts for a while (a link gone silent: Zenoh's 1 s lease may expire). Each
payload carries its robot, step and put time, so losses, duplicates, reordering and delays are
counted against what was published, not against either mechanism's own count.

Robot-side cost: CPU time of each put call (the calling thread, ``time.thread_time_ns``) and of
the whole child process over the publishing window (every Zenoh thread), both as ratios against
the plain child's, measured in the same run; and the memory B's cache holds, from the resident
size of extra advanced publishers filled to the brim, less the same puts without a cache.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import resource
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import zenoh
from _common import free_endpoint, guarded_main, machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for tests.relay
from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import RobotState, decode, encode
from cohesive.protocols.sequence import (
    CACHE_SAMPLES,
    HEARTBEAT,
    declare_recovering_subscriber,
    declare_sequenced_publisher,
)
from cohesive.protocols.session import NetworkOptions, open_session
from tests.relay import FaultRelay

Kind = Literal["plain", "counting", "advanced"]
KINDS: tuple[Kind, ...] = ("plain", "counting", "advanced")
LABELS: dict[Kind, str] = {"plain": "plain", "counting": "A", "advanced": "B"}
PUBLISH_SECONDS = 25.0
"""How long every child publishes [s]."""
START_DELAY = 0.5
"""Seconds from the go signal to the first put, so that every child starts on the same tick."""
CHILD_START = 20.0
"""Seconds a child may take to import, connect and see the recorder's subscription."""
QUIET = 2.0
"""Seconds without a new sample after which the recorder is taken to have everything."""
SETTLE_MAX = 15.0
"""Most seconds to wait, after publishing, for samples still on their way."""
GRACE = 10.0
"""Seconds a child gets to finish after being told to, before it is killed."""
POLL = 0.005
"""The settle loop's polling interval [s]."""
MEMORY_PUBLISHERS = 20
MEMORY_SAMPLES = 1000
"""Extra advanced publishers, and samples cached by each, to weigh B's cache."""


@dataclass(frozen=True)
class Fault:
    """What the relay does, ``at`` seconds after the first put, for ``seconds``."""

    at: float
    kind: Literal["cut", "stall"]
    seconds: float


FAULTS = (
    Fault(2.0, "cut", 0.2),
    Fault(5.0, "stall", 0.2),
    Fault(8.0, "cut", 1.0),
    Fault(12.0, "stall", 1.5),
    Fault(17.0, "stall", 4.0),
)
"""Short ones (a cut costs a reconnect, a 0.2 s stall only delays), one beyond the 1 s lease,
and one beyond B's cache (4 s at 33 Hz is 132 samples per key, over the default cache of 100)."""


# --- the robot side (child processes) -----------------------------------------------------


def fleet_of(kind: Kind) -> str:
    """Each kind publishes in a fleet of its own, so one recorder session tells them apart."""
    return f"bench-{kind}"


def state_keys(kind: Kind, robots: int) -> list[str]:
    """The state keys of robots r1…r<robots> in ``kind``'s fleet."""
    return [keys.robot_state(fleet_of(kind), f"r{k + 1}") for k in range(robots)]


def state_payload(robot: int, step: int, now: float) -> bytes:
    """A RobotState of robot r<robot> at update ``step``, put at ``now`` (monotonic [s])."""
    return encode(
        RobotState(
            robot=f"r{robot + 1}",
            step=step,
            time=now,
            position=(0.0, 0.001 * step, 0.0),
            origin=(0.0, 0.001 * step, 0.0),
            force=(0.0, -0.5, 0.0),
            velocity=(0.0, 0.01, 0.0),
            command_time=now,
            hold_after=0.03,
            law="dsr",
            running=True,
        )
    )


class Putter(Protocol):
    """What every kind of publisher offers the loop."""

    def put(self, payload: bytes) -> None: ...

    def undeclare(self) -> None: ...


class PlainPublisher:
    """A bare Zenoh publisher."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._publisher = publisher

    def put(self, payload: bytes) -> None:
        self._publisher.put(payload)

    def undeclare(self) -> None:
        self._publisher.undeclare()  # type: ignore[no-untyped-call]


_NUMBER = struct.Struct("<Q")
"""A's attachment: the publisher's count, u64 little-endian."""


class CountingPublisher:
    """A: a Zenoh publisher that attaches its count of samples put (from 0)."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._publisher = publisher
        self._sent = 0

    def put(self, payload: bytes) -> None:
        self._publisher.put(payload, attachment=_NUMBER.pack(self._sent))
        self._sent += 1

    def undeclare(self) -> None:
        self._publisher.undeclare()  # type: ignore[no-untyped-call]


class GapCounter:
    """A's observer: counts skipped in the attachments, over every key."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}
        self.total = 0

    def observe(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        if attachment is None:
            return
        key, (number,) = str(sample.key_expr), _NUMBER.unpack(attachment.to_bytes())
        expected = self._next.get(key)
        if expected is not None and number > expected:
            self.total += number - expected
        self._next[key] = number + 1


def declare(kind: Kind, session: zenoh.Session, key: str, cache: int) -> Putter:
    """A publisher of ``kind`` on ``key``, congestion control DROP."""
    drop = zenoh.CongestionControl.DROP
    if kind == "plain":
        return PlainPublisher(session.declare_publisher(key, congestion_control=drop))
    if kind == "counting":
        return CountingPublisher(session.declare_publisher(key, congestion_control=drop))
    return declare_sequenced_publisher(session, key, drop, cache)


def wait_for_match(session: zenoh.Session, names: Sequence[str], limit: float) -> None:
    """Return once a subscriber matches every key (probed with plain publishers, undeclared
    again); RuntimeError after ``limit`` s."""
    probes = [session.declare_publisher(name) for name in names]
    try:
        give_up = time.monotonic() + limit
        # matching_status is a MatchingStatus object (its stub says bool)
        while not all(p.matching_status.matching for p in probes):  # type: ignore[attr-defined]
            if time.monotonic() > give_up:
                raise RuntimeError("no subscriber matched the publisher's keys")
            time.sleep(POLL)
    finally:
        for probe in probes:
            probe.undeclare()  # type: ignore[no-untyped-call]


def publish(publishers: Sequence[Putter], rate: float, t0: float, ticks: int) -> dict[str, Any]:
    """Put one state per publisher every 1/rate s from ``t0`` (monotonic) for ``ticks`` ticks,
    sleeping to absolute deadlines as the agents do; what it cost."""
    put_times: list[float] = []
    put_cpu_ns: list[int] = []
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu0, wall0 = usage.ru_utime + usage.ru_stime, time.monotonic()
    for tick in range(ticks):
        delay = t0 + tick / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic()
        put_times.append(now)
        for robot, publisher in enumerate(publishers):
            payload = state_payload(robot, tick, now)
            began = time.thread_time_ns()
            publisher.put(payload)
            put_cpu_ns.append(time.thread_time_ns() - began)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "put_times": put_times,
        "put_cpu_ns": put_cpu_ns,
        "process_cpu_s": usage.ru_utime + usage.ru_stime - cpu0,
        "wall_s": time.monotonic() - wall0,
        "payload_bytes": len(state_payload(0, ticks, time.monotonic())),
    }


def resident_bytes() -> int:
    """This process's resident set size [B] (Linux)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize()


def cached_sample_bytes(session: zenoh.Session) -> float:
    """Resident bytes one cached sample costs: MEMORY_PUBLISHERS advanced publishers (on keys
    nobody subscribes to) filled with MEMORY_SAMPLES states each, less the same puts through
    plain publishers."""
    growth: dict[Kind, int] = {}
    for kind in ("plain", "advanced"):
        fleet = f"bench-memory-{kind}"
        names = [keys.robot_state(fleet, f"m{k}") for k in range(MEMORY_PUBLISHERS)]
        publishers = [declare(kind, session, name, MEMORY_SAMPLES) for name in names]
        before = resident_bytes()
        for step in range(MEMORY_SAMPLES):
            now = time.monotonic()
            for k, publisher in enumerate(publishers):
                publisher.put(state_payload(k, step, now))
        growth[kind] = resident_bytes() - before
        for publisher in publishers:
            publisher.undeclare()
    return (growth["advanced"] - growth["plain"]) / (MEMORY_PUBLISHERS * MEMORY_SAMPLES)


def publisher_main(kind: Kind, endpoint: str, robots: int, rate: float, cache: int) -> int:
    """Child mode: connect through the relay, say "ready", publish on "go <t0>", print the
    cost as a JSON line; on "finish" (B also weighs its cache) close and exit."""
    try:
        session = open_session(NetworkOptions(connect=(endpoint,)), "client")
    except UserError as exc:  # the relay is gone: the benchmark stopped
        raise RuntimeError(str(exc)) from None
    publishers: list[Putter] = []
    try:
        names = state_keys(kind, robots)
        wait_for_match(session, names, CHILD_START)
        publishers = [declare(kind, session, name, cache) for name in names]
        print("ready", flush=True)
        go = sys.stdin.readline().split()
        if go[:1] != ["go"]:
            return 1  # the benchmark gave up before the start
        report = publish(publishers, rate, float(go[1]), round(PUBLISH_SECONDS * rate))
        print(json.dumps(report), flush=True)
        sys.stdin.readline()
        weighed = cached_sample_bytes(session) if kind == "advanced" else None
        print(json.dumps({"cached_sample_bytes": weighed}), flush=True)
        return 0
    finally:
        for publisher in publishers:
            publisher.undeclare()
        session.close()  # type: ignore[no-untyped-call]


# --- the recorder side (this process) -----------------------------------------------------


class Tap:
    """A subscriber callback that stamps the receipt (monotonic [ns]) and queues the sample,
    the recorder's callback; read ``items`` once the run is over."""

    def __init__(self) -> None:
        self._inbox: queue.SimpleQueue[tuple[int, zenoh.Sample]] = queue.SimpleQueue()

    def __call__(self, sample: zenoh.Sample) -> None:
        self._inbox.put((time.monotonic_ns(), sample))

    @property
    def count(self) -> int:
        return self._inbox.qsize()

    def items(self) -> Iterator[tuple[int, zenoh.Sample]]:
        while not self._inbox.empty():
            yield self._inbox.get_nowait()


@dataclass
class Stream:
    """What one subscription delivered, against what was published."""

    received: int = 0
    seen: set[tuple[str, int]] = field(default_factory=set)
    """(robot, step) of every distinct state delivered."""
    duplicates: int = 0
    out_of_order: int = 0
    """Samples older than one already delivered on the same key."""
    gaps: int = 0
    """What GapCounter counted from the attachments (A only)."""
    delays: dict[tuple[str, int], float] = field(default_factory=dict)
    """(robot, step) → receipt − put [s] of its first delivery."""


def read_stream(tap: Tap) -> Stream:
    """Decode and count what ``tap`` queued, in arrival order."""
    stream, newest, gaps = Stream(), dict[str, int](), GapCounter()
    for received_ns, sample in tap.items():
        key = str(sample.key_expr)
        state = decode(sample.payload.to_bytes(), RobotState)
        gaps.observe(sample)
        stream.received += 1
        mark = (state.robot, state.step)
        if mark in stream.seen:
            stream.duplicates += 1
        elif state.step < newest.get(key, -1):
            stream.out_of_order += 1
        stream.seen.add(mark)
        newest[key] = max(newest.get(key, -1), state.step)
        stream.delays.setdefault(mark, received_ns / 1e9 - state.time)
    stream.gaps = gaps.total
    return stream


@dataclass
class Recorder:
    """One recorder session's subscriptions: plain, A, B and B's live witness."""

    taps: dict[str, Tap]
    missed: list[int]
    """Miss.nb of every miss B reported (given up, not recovered)."""
    entities: list[Any]


def subscribe(session: zenoh.Session) -> Recorder:
    """Declare every subscription the recorder side needs."""
    taps = {name: Tap() for name in ("plain", "counting", "advanced", "witness")}
    missed: list[int] = []
    entities: list[Any] = [
        session.declare_subscriber(keys.whole_fleet(fleet_of("plain")), taps["plain"]),
        session.declare_subscriber(keys.whole_fleet(fleet_of("counting")), taps["counting"]),
        session.declare_subscriber(keys.whole_fleet(fleet_of("advanced")), taps["witness"]),
    ]
    advanced = declare_recovering_subscriber(
        session, keys.whole_fleet(fleet_of("advanced")), taps["advanced"]
    )
    entities += [
        advanced.sample_miss_listener(lambda miss: missed.append(miss.nb)),
        advanced,
    ]
    return Recorder(taps, missed, entities)


def undeclare_all(entities: Sequence[Any]) -> None:
    """Undeclare in order (advanced entities explicitly: see the Zenoh notes)."""
    for entity in entities:
        entity.undeclare()


# --- the run --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cost:
    """What publishing cost one child."""

    puts: int
    put_cpu_mean_us: float
    put_cpu_median_us: float
    process_cpu_per_put_us: float
    process_cpu_share: float
    """Process CPU time ÷ wall time over the publishing window [fraction of one core]."""


@dataclass(frozen=True)
class Outcome:
    """What the recorder made of one kind's samples."""

    published: int
    received: int
    lost: int
    """Published and never delivered."""
    detected: int
    """Samples the mechanism itself knew were missing (A: GapCounter; B: reported misses plus
    recovered)."""
    recovered: int
    """Delivered only through B's recovery (never live)."""
    duplicates: int
    out_of_order: int
    live_delay_median_ms: float
    """Median receipt − put of the states that also came live (B: held back or not)."""
    delay_max_ms: float
    """Largest receipt − put, recovered states included."""
    lost_by_fault: list[int]
    """Lost samples put before the first fault, then in each fault's window (to the next)."""


@dataclass(frozen=True)
class Run:
    """One whole run."""

    outcomes: dict[str, Outcome]
    costs: dict[str, Cost]
    cached_sample_bytes: float
    payload_bytes: int
    missed_reported: int
    relay_connections: int
    wall_s: float


def cost_of(report: dict[str, Any]) -> Cost:
    cpu = report["put_cpu_ns"]
    return Cost(
        puts=len(cpu),
        put_cpu_mean_us=statistics.fmean(cpu) / 1e3,
        put_cpu_median_us=statistics.median(cpu) / 1e3,
        process_cpu_per_put_us=report["process_cpu_s"] / len(cpu) * 1e6,
        process_cpu_share=report["process_cpu_s"] / report["wall_s"],
    )


def window_of(put_time: float, t0: float) -> int:
    """0 before the first fault, i + 1 from fault i's start to the next one's."""
    return sum(1 for fault in FAULTS if put_time >= t0 + fault.at)


def lost_by_window(
    seen: set[tuple[str, int]], robots: int, put_times: Sequence[float], t0: float
) -> list[int]:
    counts = [0] * (len(FAULTS) + 1)
    for step, put_time in enumerate(put_times):
        for robot in range(robots):
            if (f"r{robot + 1}", step) not in seen:
                counts[window_of(put_time, t0)] += 1
    return counts


def outcome_of(
    stream: Stream,
    robots: int,
    put_times: Sequence[float],
    t0: float,
    recovery: tuple[Stream, int] | None = None,
) -> Outcome:
    """What ``stream`` holds against the ``robots`` × ``len(put_times)`` states published; with
    ``recovery`` = (what came live, misses B reported), B's recovered and detected counts."""
    live = recovery[0].seen if recovery else stream.seen
    live_delays = [delay for mark, delay in stream.delays.items() if mark in live]
    recovered = len(stream.seen - live)
    return Outcome(
        published=robots * len(put_times),
        received=stream.received,
        lost=robots * len(put_times) - len(stream.seen),
        detected=recovery[1] + recovered if recovery else stream.gaps,
        recovered=recovered,
        duplicates=stream.duplicates,
        out_of_order=stream.out_of_order,
        live_delay_median_ms=statistics.median(live_delays) * 1e3 if live_delays else 0.0,
        delay_max_ms=max(stream.delays.values(), default=0.0) * 1e3,
        lost_by_fault=lost_by_window(stream.seen, robots, put_times, t0),
    )


class Child:
    """A publisher child process; a thread queues its output lines (None at its end)."""

    def __init__(self, kind: Kind, endpoint: str, args: argparse.Namespace) -> None:
        argv = [sys.executable, str(Path(__file__).resolve()), "--publisher", kind]
        argv += ["--endpoint", endpoint, "--robots", str(args.robots)]
        argv += ["--rate", repr(args.rate), "--cache", str(args.cache)]
        # A session of its own: Ctrl-C reaches this process only, which ends the children.
        self.process = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True
        )
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        threading.Thread(target=self._read, name=f"child-{kind}", daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line.strip())
        self._lines.put(None)

    def line(self, limit: float, what: str) -> str:
        """The child's next line within ``limit`` s; RuntimeError naming ``what`` otherwise."""
        try:
            line = self._lines.get(timeout=limit)
        except queue.Empty:
            line = None
        if line is None:
            raise RuntimeError(
                f"a publisher child gave no {what} (exit code {self.process.poll()})"
            )
        return line

    def send(self, line: str) -> None:
        """Write ``line`` to the child; RuntimeError if it is gone."""
        assert self.process.stdin is not None
        try:
            self.process.stdin.write(line + "\n")
            self.process.stdin.flush()
        except OSError:
            code = self.process.poll()
            raise RuntimeError(f"a publisher child exited early (code {code})") from None


def end_children(children: Sequence[Child]) -> None:
    """Close each child's input (its cue to finish), give it GRACE s to exit, then SIGTERM it,
    then SIGKILL; reap all."""
    for child in children:
        if child.process.stdin is not None:
            with contextlib.suppress(OSError):  # the child may be gone already
                child.process.stdin.close()
    for child in children:
        for stop in (None, child.process.terminate, child.process.kill):
            if stop is not None:
                stop()
            try:
                child.process.wait(GRACE)
                break
            except subprocess.TimeoutExpired:
                continue


def apply_faults(relay: FaultRelay, t0: float) -> None:
    """Cut or stall the relay at each fault's moment."""
    for fault in FAULTS:
        delay = t0 + fault.at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        (relay.cut if fault.kind == "cut" else relay.stall)(fault.seconds)


def settle(taps: Sequence[Tap]) -> None:
    """Wait until no tap has received anything for QUIET s (SETTLE_MAX s at most)."""
    give_up = time.monotonic() + SETTLE_MAX
    last, quiet_since = -1, time.monotonic()
    while time.monotonic() < give_up:
        count = sum(tap.count for tap in taps)
        if count != last:
            last, quiet_since = count, time.monotonic()
        elif time.monotonic() - quiet_since >= QUIET:
            return
        time.sleep(POLL)


def measure(args: argparse.Namespace) -> Run:
    """One run: router, relay, recorder session, three children, the faults."""
    started = time.perf_counter()
    router_endpoint = free_endpoint()
    router = open_session(NetworkOptions(listen=(router_endpoint,)), "router")
    relay: FaultRelay | None = None
    recorder_session: zenoh.Session | None = None
    recorder: Recorder | None = None
    children: dict[Kind, Child] = {}
    try:
        relay = FaultRelay(int(router_endpoint.rsplit(":", 1)[1]))
        recorder_session = open_session(NetworkOptions(connect=(router_endpoint,)), "client")
        recorder = subscribe(recorder_session)
        for kind in KINDS:
            children[kind] = Child(kind, relay.endpoint, args)
        for child in children.values():
            if child.line(CHILD_START, "ready line") != "ready":
                raise RuntimeError("a publisher child did not get ready")
        t0 = time.monotonic() + START_DELAY
        for child in children.values():
            child.send(f"go {t0!r}")
        apply_faults(relay, t0)
        reports = {
            kind: json.loads(child.line(PUBLISH_SECONDS + CHILD_START, "report"))
            for kind, child in children.items()
        }
        settle(list(recorder.taps.values()))
        for child in children.values():
            child.send("finish")
        weighed = json.loads(children["advanced"].line(CHILD_START, "cache weight"))
        streams = {name: read_stream(tap) for name, tap in recorder.taps.items()}
        missed = sum(recorder.missed)
        connections = relay.connections
    finally:
        end_children(list(children.values()))
        if recorder is not None:
            undeclare_all(recorder.entities)
        if recorder_session is not None:
            recorder_session.close()  # type: ignore[no-untyped-call]
        if relay is not None:
            relay.close()
        router.close()  # type: ignore[no-untyped-call]
    times = {kind: reports[kind]["put_times"] for kind in KINDS}
    outcomes = {
        "plain": outcome_of(streams["plain"], args.robots, times["plain"], t0),
        "A": outcome_of(streams["counting"], args.robots, times["counting"], t0),
        "B": outcome_of(
            streams["advanced"], args.robots, times["advanced"], t0, (streams["witness"], missed)
        ),
        "B live": outcome_of(streams["witness"], args.robots, times["advanced"], t0),
    }
    return Run(
        outcomes=outcomes,
        costs={LABELS[kind]: cost_of(reports[kind]) for kind in KINDS},
        cached_sample_bytes=weighed["cached_sample_bytes"],
        payload_bytes=reports["plain"]["payload_bytes"],
        missed_reported=missed,
        relay_connections=connections,
        wall_s=time.perf_counter() - started,
    )


def fault_label(index: int) -> str:
    if index == 0:
        return "before any fault"
    fault = FAULTS[index - 1]
    return f"{fault.kind} {fault.seconds:g} s at {fault.at:g} s"


def format_report(run: Run, args: argparse.Namespace) -> str:
    info = machine(zenoh="eclipse-zenoh")
    plain, a, b, b_live = (run.outcomes[k] for k in ("plain", "A", "B", "B live"))
    cost = run.costs
    per_robot_kib = args.cache * run.cached_sample_bytes / 1024
    lines = [
        "recorder losses on a faulty link: CountingPublisher + GapCounter (A) against "
        "zenoh.ext advanced pub/sub (B)",
        f"python {info['python']}, zenoh {info['zenoh']}, {info['cpus']} cpus "
        f"({info['machine']}); {args.robots} robots at {args.rate:g} Hz for "
        f"{PUBLISH_SECONDS:g} s, RobotState payloads of {run.payload_bytes} B",
        f"B: cache {args.cache} samples per key, heartbeat {HEARTBEAT:g} s, timestamping on; "
        f"relay connections {run.relay_connections}",
        "",
        f"  {'lost, by when they were put':<34}{'plain':>7}{'A':>7}{'B':>7}{'B live':>8}",
    ]
    for i in range(len(FAULTS) + 1):
        lines.append(
            f"  {fault_label(i):<34}{plain.lost_by_fault[i]:>7}{a.lost_by_fault[i]:>7}"
            f"{b.lost_by_fault[i]:>7}{b_live.lost_by_fault[i]:>8}"
        )
    rows: list[tuple[str, Callable[[Outcome], str]]] = [
        ("published", lambda o: f"{o.published}"),
        ("lost (never recorded)", lambda o: f"{o.lost}"),
        ("detected missing", lambda o: f"{o.detected}"),
        ("recovered", lambda o: f"{o.recovered}"),
        ("duplicates", lambda o: f"{o.duplicates}"),
        ("out of order", lambda o: f"{o.out_of_order}"),
        ("delay median, live states [ms]", lambda o: f"{o.live_delay_median_ms:.2f}"),
        ("delay max [ms]", lambda o: f"{o.delay_max_ms:.0f}"),
    ]
    lines += ["", f"  {'recorder side':<34}{'plain':>7}{'A':>7}{'B':>7}{'B live':>8}"]
    for name, show in rows:
        lines.append(f"  {name:<34}{show(plain):>7}{show(a):>7}{show(b):>7}{show(b_live):>8}")
    base = cost["plain"]
    lines += [
        f"  B reported {run.missed_reported} samples missed for good; 'B live' is a plain "
        "subscriber on B's keys in the recorder's session",
        "",
        f"  {'robot side':<34}{'plain':>7}{'A':>7}{'B':>7}",
        f"  {'put CPU, mean [µs]':<34}"
        + "".join(f"{cost[k].put_cpu_mean_us:>7.1f}" for k in ("plain", "A", "B")),
        f"  {'put CPU, mean ÷ plain':<34}"
        + "".join(
            f"{cost[k].put_cpu_mean_us / base.put_cpu_mean_us:>7.2f}" for k in ("plain", "A", "B")
        ),
        f"  {'put CPU, median [µs]':<34}"
        + "".join(f"{cost[k].put_cpu_median_us:>7.1f}" for k in ("plain", "A", "B")),
        f"  {'process CPU per put [µs]':<34}"
        + "".join(f"{cost[k].process_cpu_per_put_us:>7.0f}" for k in ("plain", "A", "B")),
        f"  {'process CPU per put ÷ plain':<34}"
        + "".join(
            f"{cost[k].process_cpu_per_put_us / base.process_cpu_per_put_us:>7.2f}"
            for k in ("plain", "A", "B")
        ),
        f"  {'process CPU [% of a core]':<34}"
        + "".join(f"{100 * cost[k].process_cpu_share:>7.2f}" for k in ("plain", "A", "B")),
        f"  B's cache: {run.cached_sample_bytes:.0f} B per cached sample, {per_robot_kib:.0f} KiB "
        f"per robot key at {args.cache} samples, {args.robots * per_robot_kib:.0f} KiB for "
        f"{args.robots}",
        "",
        f"whole run {run.wall_s:.1f} s",
    ]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/sequence.py",
        description=(
            "Samples the recorder loses when the robots' link is cut or stalls (a "
            "fault-injecting relay on loopback): numbered publishers and GapCounter (A) against "
            "zenoh.ext's advanced publisher cache and subscriber recovery (B), with the CPU per "
            "put of each as a ratio against a plain Zenoh put in the same run, and the memory "
            "of B's cache."
        ),
    )
    ap.add_argument("--robots", type=int, default=4, help="state keys, one per robot (default: 4)")
    ap.add_argument("--rate", type=float, default=33.0, help="puts per key [Hz] (default: 33)")
    ap.add_argument(
        "--cache",
        type=int,
        default=CACHE_SAMPLES,
        help=f"B's cache per key [samples] (default: {CACHE_SAMPLES})",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    ap.add_argument("--publisher", choices=KINDS, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the report (or JSON)."""
    if args.publisher:
        return publisher_main(args.publisher, args.endpoint, args.robots, args.rate, args.cache)
    if args.robots < 1 or not 1.0 <= args.rate <= 1000.0 or args.cache < 1:
        parser().error("--robots and --cache must be ≥ 1, --rate between 1 and 1000 Hz")
    result = measure(args)
    if args.json:
        report = {
            "robots": args.robots,
            "rate": args.rate,
            "cache": args.cache,
            "heartbeat": HEARTBEAT,
            "seconds": PUBLISH_SECONDS,
            "faults": [asdict(fault) for fault in FAULTS],
            **machine(zenoh="eclipse-zenoh"),
            **asdict(result),
        }
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
    else:
        print(format_report(result, args))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("sequence.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
