"""Recorder throughput (messages/s) from a Zenoh publisher on loopback, against a raw MCAP
writer writing the same messages in the same run.

The recorder is ``cohesive.viewer.recorder.Recorder`` with a ``Recording`` (what
``cohesive record`` runs), alone in this process. A publisher child process
(``bench/_publish.py``) hosts the router the recorder connects to as a client, and publishes
``--messages`` RobotState payloads (about 250 B) round-robin on ``--robots`` state keys as fast
as it can, with congestion control BLOCK, so the network drops nothing. The recorder's rate is
messages written ÷ (the moment the last one was written − the first one's receipt). The
baseline is ``mcap.writer.Writer`` with the same chunk size and compression, one
``add_message`` per message with a ``time.time_ns()`` log time, in this process: no Zenoh, no
queue, no thread. ``recorder/raw`` is the figure to compare across machines; ``lost`` is
published − in the finished file (every payload read back is compared with what was sent).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import zenoh
from _common import free_endpoint, guarded_main, machine
from _publish import payloads, robot_keys
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from cohesive.protocols.recording_format import MESSAGE_ENCODING
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.viewer.recorder import Recorder
from cohesive.viewer.recording import CHUNK_SIZE, Recording

PUBLISH = Path(__file__).resolve().with_name("_publish.py")
FLEET = "bench"
AIM = 100_000.0
"""The aim [messages/s], with nothing lost."""
STALL = 10.0
"""Seconds without a message written (the first one included) after which the rest count as
lost."""
GRACE = 5.0
"""Seconds the publisher gets to exit after SIGTERM before SIGKILL."""


@dataclass(frozen=True)
class Raw:
    """One baseline run."""

    messages: int
    seconds: float
    rate: float


@dataclass(frozen=True)
class Recorded:
    """One recorder run."""

    published: int
    written: int
    in_file: int
    lost: int
    seconds: float
    """First message's receipt to the last one written."""
    rate: float
    """Messages written per second over ``seconds``."""
    publish_rate: float
    """The publisher's own rate: the most the recorder could have been offered."""
    peak_backlog: int
    """Most messages received and not yet written, sampled every millisecond."""


def raw(count: int, robots: int) -> Raw:
    """Write ``count`` payloads with a bare MCAP writer to a temporary file."""
    data = payloads(count, robots)
    topics = robot_keys(FLEET, robots)
    with tempfile.TemporaryFile() as output:
        began = time.perf_counter()
        writer = Writer(output, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start()
        channels = [writer.register_channel(t, MESSAGE_ENCODING, 0) for t in topics]
        for i, payload in enumerate(data):
            now = time.time_ns()
            writer.add_message(channels[i % robots], now, payload, now)
        writer.finish()  # type: ignore[no-untyped-call]
        seconds = time.perf_counter() - began
    return Raw(count, seconds, count / seconds)


def recorded(count: int, robots: int) -> Recorded:
    """Record ``count`` messages from a publisher child process that hosts the router."""
    endpoint = free_endpoint()
    expected = payloads(count, robots)
    argv = [sys.executable, str(PUBLISH), "--listen", endpoint, "--fleet", FLEET]
    child = subprocess.Popen(
        [*argv, "--messages", str(count), "--robots", str(robots)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    folder = tempfile.TemporaryDirectory(prefix="bench-recorder-")
    path = Path(folder.name) / "bench.mcap"
    client: zenoh.Session | None = None
    try:
        if child.stdout is None or child.stdout.readline().strip() != "listening":
            raise RuntimeError(f"the publisher did not start (code {child.poll()})")
        client = open_session(NetworkOptions(connect=(endpoint,)), "client")
        with path.open("xb") as output:
            recording = Recording(output, {})
            recorder = Recorder(client, FLEET, recording)
            recorder.start()
            done_ns, peak = wait_written(recorder, count)
            recorder.stop()
            recording.finish()
        client.close()  # type: ignore[no-untyped-call]
        client = None
        out, _ = child.communicate(input="", timeout=GRACE)  # closing stdin lets it exit
        report: dict[str, Any] = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        if "published" not in report:
            raise RuntimeError(f"the publisher failed: {report.get('error', child.returncode)}")
        first_ns, in_file = check_file(path, expected)
    finally:
        if client is not None:
            client.close()  # type: ignore[no-untyped-call]
        if child.poll() is None:
            child.terminate()
            try:
                child.wait(GRACE)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        folder.cleanup()
    seconds = (done_ns - first_ns) / 1e9
    return Recorded(
        published=report["published"],
        written=recorder.written,
        in_file=in_file,
        lost=report["published"] - in_file,
        seconds=seconds,
        rate=recorder.written / seconds,
        publish_rate=report["published"] / report["seconds"],
        peak_backlog=peak,
    )


def wait_written(recorder: Recorder, count: int) -> tuple[int, int]:
    """Poll every millisecond until ``count`` messages are written, or nothing more is written
    for ``STALL`` s; (time of the last write [ns], peak backlog)."""
    peak, last, last_ns = 0, 0, time.time_ns()
    while recorder.written < count:
        peak = max(peak, recorder.backlog)
        if recorder.written != last:
            last, last_ns = recorder.written, time.time_ns()
        elif time.time_ns() - last_ns > STALL * 1e9:
            return last_ns, peak
        time.sleep(0.001)  # polling interval: the rate's resolution over a run of seconds
    return time.time_ns(), peak


def check_file(path: Path, expected: list[bytes]) -> tuple[int, int]:
    """(first log time [ns], messages) of the finished file; RuntimeError unless it holds a
    prefix of ``expected`` (verbatim, in order)."""
    with path.open("rb") as handle:
        reader = make_reader(handle)
        if reader.get_summary() is None:
            raise RuntimeError("the recording has no summary")
        messages = [message for _, _, message in reader.iter_messages(log_time_order=False)]
    if [m.data for m in messages] != expected[: len(messages)]:
        raise RuntimeError("the recording's payloads differ from those published")
    return min(m.log_time for m in messages), len(messages)


def best_of(runs: Sequence[Callable[[], Any]], repeats: int) -> list[list[Any]]:
    """Every result of ``repeats`` rounds of ``runs``, interleaved so that all see the same load."""
    results: list[list[Any]] = [[] for _ in runs]
    for _ in range(repeats):
        for k, run in enumerate(runs):
            results[k].append(run())
    return results


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/recorder.py",
        description=(
            "Messages per second the recorder writes when a publisher process sends as fast as "
            "it can through a router on loopback, against a bare MCAP writer writing the same "
            "payloads in this process. 'recorder/raw' is the figure to compare across machines."
        ),
    )
    ap.add_argument("--messages", type=int, default=200_000, help="per run (default: 200000)")
    ap.add_argument("--robots", type=int, default=4, help="state keys (default: 4)")
    ap.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="rounds of (raw, recorder), interleaved; the fastest of each counts (default: 3)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the report (or JSON)."""
    if args.messages < 1000 or args.robots < 1 or args.repeats < 1:
        parser().error("--messages must be ≥ 1000, --robots and --repeats ≥ 1")
    started = time.perf_counter()
    raws, records = best_of(
        [lambda: raw(args.messages, args.robots), lambda: recorded(args.messages, args.robots)],
        args.repeats,
    )
    best_raw = max(raws, key=lambda r: r.rate)
    best = max(records, key=lambda r: r.rate)
    lost = max(r.lost for r in records)
    ratio = best.rate / best_raw.rate
    met = best.rate >= AIM and lost == 0
    wall_s = time.perf_counter() - started
    if args.json:
        report = {
            "messages": args.messages,
            "robots": args.robots,
            "repeats": args.repeats,
            **machine(zenoh="eclipse-zenoh", mcap="mcap"),
            "raw": [asdict(r) for r in raws],
            "recorder": [asdict(r) for r in records],
            "recorder_per_s": best.rate,
            "raw_per_s": best_raw.rate,
            "recorder_over_raw": ratio,
            "lost": lost,
            "aim_met": met,
            "wall_s": wall_s,
        }
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
        return 0
    info = machine(zenoh="eclipse-zenoh", mcap="mcap")
    print(
        f"cohesive recorder vs a raw MCAP writer — best of {args.repeats}, {args.messages} "
        f"RobotState messages on {args.robots} keys\n"
        f"python {info['python']}, zenoh {info['zenoh']}, mcap {info['mcap']}, "
        f"{info['cpus']} cpus ({info['machine']})\n\n"
        f"  raw mcap writer    {best_raw.rate:>9.0f} msg/s\n"
        f"  recorder           {best.rate:>9.0f} msg/s  (publisher offered "
        f"{best.publish_rate:.0f} msg/s; peak backlog {best.peak_backlog} messages)\n"
        f"  recorder/raw       {ratio:>9.2f}\n"
        f"  lost               {lost:>9d}  (worst run: published − in the file)\n\n"
        f"aim ≥ {AIM:.0f} msg/s with none lost: {'met' if met else 'NOT met'}\n"
        f"whole run {wall_s:.1f} s"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("recorder.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
