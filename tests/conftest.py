"""Shared fixtures: run the ``cohesive`` command in-process, write scenario files, and run a
test against each firmware the emulator plays. Every agent a test starts keeps its black-box
log in a folder of the test session's, not in the user's state folder."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from cohesive.cli import main

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


@dataclass(frozen=True)
class Outcome:
    """Exit code and captured streams of one ``cohesive`` run."""

    code: int
    out: str
    err: str

    def json(self) -> Any:
        return json.loads(self.out)


@pytest.fixture(autouse=True, scope="session")
def _robot_logs_in_a_temporary_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """$STATE_DIRECTORY, the agents' default log folder, for the session (children inherit it)."""
    previous = os.environ.get("STATE_DIRECTORY")
    os.environ["STATE_DIRECTORY"] = str(tmp_path_factory.mktemp("robot-logs"))
    yield
    if previous is None:
        del os.environ["STATE_DIRECTORY"]
    else:
        os.environ["STATE_DIRECTORY"] = previous


@pytest.fixture(params=["python", "c"])
def firmware_kind(request: pytest.FixtureRequest) -> str:
    """The emulator's MCU code (``cohesive emulate --firmware``): the Python model, then the
    reference firmware in C; a test taking it runs against both."""
    kind: str = request.param
    return kind


@pytest.fixture
def cohesive(capsys: pytest.CaptureFixture[str]) -> Callable[..., Outcome]:
    """Run ``cohesive ARGS…`` in this process; argparse's own exits are caught too."""

    def run(*argv: str) -> Outcome:
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = int(exc.code or 0)
        captured = capsys.readouterr()
        return Outcome(code, captured.out, captured.err)

    return run


@pytest.fixture
def scenario_file(tmp_path: Path) -> Callable[[str], Path]:
    """Write TOML text to a file named bad.toml and return its path."""

    def write(text: str, name: str = "bad.toml") -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write
