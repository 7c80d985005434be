"""Record every message of a fleet to an MCAP file until Ctrl-C or SIGTERM, or salvage a
recording that a crash cut off.

The recorder only subscribes (cohesive/<fleet>/**), as a client of the trial's router (the one
`cohesive up` or `cohesive router` hosts). One MCAP channel per key, with the JSON Schema of the
key's message struct; payloads verbatim (msgpack), malformed ones too (the summary counts
malformed snapshots); log time = receipt, publish time = the Zenoh timestamp. zstd chunks of
at most 256 KiB, closed at least once a second: a recorder killed outright loses at most its
last chunk, and --salvage recovers the rest into an indexed file.
Publishers number and cache what they send; the recorder fetches what it missed from their
caches (late: log time after publish time), reports what it missed for good when it ends, and
writes that into the file's "gaps" metadata. With --scenario it adds a foxglove.SceneUpdate
channel (/foxglove/scene, about 10 Hz): the file opens in Foxglove's 3D panel.

One trial per file: when a later trial begins on the fleet (the twin ready or running again
after its trial ended, or its steps going back), the recorder writes nothing of it, finishes
the file and exits (code 0), saying so. Run it again for the next trial.

examples:
  cohesive record --out trial.mcap --scenario scenarios/paper.toml
  cohesive record --connect tcp/192.168.1.10:7447 --fleet lab
  cohesive record --salvage trial.mcap
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import IO, TextIO

from cohesive.protocols.session import NetworkOptions, add_network_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive record``."""
    parser.add_argument(
        "--out",
        metavar="FILE.mcap",
        help="file to write, never overwritten (default: <fleet>-<date>-<time>.mcap; with "
        "--salvage: FILE.salvaged.mcap)",
    )
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        help="scenario file whose text goes into the metadata (default: none)",
    )
    parser.add_argument(
        "--salvage",
        metavar="FILE",
        help="instead of recording: rewrite the intact part of a cut-off recording, indexed "
        "(default: none, record)",
    )
    add_network_arguments(parser, "observer")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Record until SIGINT or SIGTERM (or salvage); returns the exit code."""
    if args.salvage is not None:
        return _salvage(Path(args.salvage), args.out, out)
    return _record(args)


def _salvage(source: Path, target: str | None, out: TextIO) -> int:
    from cohesive.viewer.salvage import default_target, salvage

    destination = Path(target) if target else default_target(source)
    result = salvage(source, destination)
    end = (
        "the input was complete" if result.complete else f"reading stopped early: {result.stopped}"
    )
    out.write(
        f"recovered {result.messages} messages on {result.channels} channels from {source} "
        f"into {destination}; {end}\n"
    )
    return 0


def _record(args: argparse.Namespace) -> int:
    import threading
    import time

    from cohesive.agent.process import (
        interrupt_on_sigterm,
        say_ready,
        stop_on_signals,
        wait_on_main_thread,
    )
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.scenario import load_scenario
    from cohesive.protocols.session import network_options, open_session
    from cohesive.viewer.recorder import Recorder
    from cohesive.viewer.recording import Recording

    options = network_options(args, "observer")
    info = _info(options, args.scenario)
    scenario = load_scenario(args.scenario) if args.scenario else None
    path = Path(args.out or f"{options.fleet}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    done = threading.Event()
    with interrupt_on_sigterm():  # until the wait below, SIGTERM still finishes the file
        session = open_session(options, "client")
        try:
            with _create(path) as output:
                recording = Recording(output, info)
                recorder = Recorder(
                    session,
                    options.fleet,
                    recording,
                    on_failure=done.set,
                    scenario=scenario,
                    on_next_trial=done.set,
                )
                started = time.monotonic()
                try:
                    recorder.start()
                    with stop_on_signals(done.set):  # before the line: a Ctrl-C after it is clean
                        say_ready(
                            f"cohesive record: recording {recorder.key} to {path}; "
                            "Ctrl-C or SIGTERM ends it",
                            sys.stderr,
                        )
                        wait_on_main_thread(done)
                finally:
                    recorder.stop()
                    recording.finish()
        except OSError as exc:
            raise UserError(
                f"--out: writing {path} failed: {exc.strerror or exc}; "
                f"`cohesive record --salvage {path}` recovers what was written"
            ) from None
        finally:
            session.close()  # type: ignore[no-untyped-call]
    lost = recorder.received - recorder.written - recorder.next_trial
    gaps = recorder.gaps
    print(
        f"cohesive record: {recorder.written} messages on {recording.channels} channels, "
        f"{path.stat().st_size:,} bytes in {time.monotonic() - started:.1f} s → {path}"
        + (f" ({lost} received but not written)" if lost else "")
        + (
            f"; {recorder.malformed} malformed snapshots (written as received)"
            if recorder.malformed
            else ""
        )
        + (
            f"; {gaps.total} messages lost in transit on {len(gaps.lost)} keys"
            if gaps.total
            else "; no gaps in the publishers' counts"
        )
        + (
            "; a later trial began on the fleet: the file holds the one before, and ends here"
            if recorder.next_trial
            else ""
        ),
        file=sys.stderr,
    )
    return 0


def _create(path: Path) -> IO[bytes]:
    """``path`` opened for writing; UserError if it exists or cannot be made."""
    from cohesive.protocols.errors import UserError

    try:
        return path.open("xb")
    except FileExistsError:
        raise UserError(f"--out: {path} exists; choose another file") from None
    except OSError as exc:
        raise UserError(f"--out: cannot create {path}: {exc.strerror}") from None


def _info(options: NetworkOptions, scenario: str | None) -> dict[str, dict[str, str]]:
    """The recording's metadata: what was recorded, by which versions, how the recorder was
    linked ("mTLS as <identity>" or "plain"), and the scenario text."""
    import datetime

    from cohesive.protocols import keys
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.messages import VERSION
    from cohesive.viewer.recording import versions

    fleet = options.fleet
    info = {
        "cohesive": {
            "fleet": fleet,
            "key": keys.whole_fleet(fleet),
            "link": f"mTLS as {options.tls.name}" if options.tls else "plain",
            "protocol version": str(VERSION),
            "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            **{f"{name} version": version for name, version in versions().items()},
        }
    }
    if scenario is not None:
        try:
            text = Path(scenario).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
            raise UserError(f"--scenario: cannot read {scenario}: {reason}") from None
        info["scenario"] = {"path": scenario, "text": text}
    return info
