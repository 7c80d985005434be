"""The emulator on an overloaded machine: when each physics step costs more than its period, it
still reads the ptys between steps (an agent's Hello is answered) and stops when closed."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import serial

from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import (
    Capabilities,
    FrameSplitter,
    Hello,
    SensorReport,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.emulator import Emulator

SCENARIO = load_scenario("scenarios/paper.toml")
ANSWER_WITHIN = 2.0
"""Seconds for the handshake and for ``close``; both take milliseconds when the loop serves."""


class OverloadOverError(Exception):
    """Ends a step loop that never returned, once the test is over."""


def test_an_overloaded_emulator_still_answers_and_stops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    emulator = Emulator(SCENARIO, ["r1"], tmp_path, seed=1)
    step = emulator.physics.step
    over = threading.Event()

    def slow_step() -> None:
        if over.is_set():
            raise OverloadOverError
        step()
        time.sleep(1.5 * emulator.physics.h)  # the step's cost: longer than its period

    monkeypatch.setattr(emulator.physics, "step", slow_step)
    emulator.start()
    closing = threading.Thread(target=emulator.close, daemon=True)
    try:
        with serial.serial_for_url(str(emulator.ports["r1"]), timeout=0.05) as port:
            splitter = FrameSplitter()
            deadline = time.monotonic() + ANSWER_WITHIN
            ticking = answered = False
            while not answered and time.monotonic() < deadline:
                frames = [
                    decode_frame(f)[1] for f in splitter.feed(port.read(max(1, port.in_waiting)))
                ]
                if not ticking and any(isinstance(f, SensorReport) for f in frames):
                    ticking = True  # the loop runs, and by now it runs behind: say Hello
                    port.write(encode_frame(Hello(), 0))
                answered = any(isinstance(f, Capabilities) for f in frames)
        assert answered, f"no Capabilities within {ANSWER_WITHIN} s of Hello"
        closing.start()
        closing.join(ANSWER_WITHIN)
        assert not closing.is_alive(), f"close() took over {ANSWER_WITHIN} s"
    finally:
        over.set()  # a loop that never returned ends now
        if closing.ident is None:
            emulator.close()
