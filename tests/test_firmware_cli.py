"""`--firmware c` on the command line: `cohesive emulate` builds the C firmware's shared library
on first use into the cache folder (XDG_CACHE_HOME/cohesive/firmware) and finds it there the
next time; without a compiler, and for what the C firmware cannot play, one line and exit code
2; `cohesive up` takes it only with --emulate."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from cohesive.twin.emulation.native_build import LIBRARY
from tests.conftest import Outcome


def _emulate(env: dict[str, str], links: Path) -> tuple[bool, int, str]:
    """(whether it became ready, exit code, stderr) of `cohesive emulate --firmware c` with
    ``env``, ended once ready."""
    process = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "emulate", "scenarios/paper.toml", "--robots",
         "r1", "--links", str(links), "--firmware", "c"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **env},
    )  # fmt: skip
    assert process.stdout is not None
    ready = any(line.strip() == "ready" for line in process.stdout)
    process.terminate()
    _, err = process.communicate(timeout=30)
    return ready, process.returncode, err


def test_the_library_is_built_on_first_use_into_the_cache_and_reused(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    ready, _, err = _emulate({"XDG_CACHE_HOME": str(cache)}, tmp_path / "a")
    assert ready, err
    built = list((cache / "cohesive" / "firmware").glob(f"*/{LIBRARY}"))
    assert len(built) == 1
    ready, _, err = _emulate(
        {"XDG_CACHE_HOME": str(cache), "CC": "/nonexistent/cc"}, tmp_path / "b"
    )
    assert ready, err  # found in the cache: no compiler needed


def test_no_compiler_is_one_line_naming_what_to_install(tmp_path: Path) -> None:
    env = {"XDG_CACHE_HOME": str(tmp_path / "empty"), "CC": "/nonexistent/cc"}
    ready, code, err = _emulate(env, tmp_path / "ports")
    assert (ready, code) == (False, 2)
    assert err.splitlines() == [
        "cohesive emulate: error: --firmware c builds the C firmware with '/nonexistent/cc', "
        "which is not installed: install a C compiler (Debian/Ubuntu: apt-get install gcc), or "
        "use --firmware python"
    ]


def test_a_version_1_rig_with_the_c_firmware_is_one_line(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[firmware]\nlink_version = 1\n", encoding="utf-8")
    process = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "emulate", "scenarios/paper.toml", "--robots",
         "r1", "--links", str(tmp_path / "ports"), "--firmware", "c", "--rig", str(rig)],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert process.returncode == 2
    assert process.stderr.splitlines() == [
        "cohesive emulate: error: [firmware] link_version = 1: the C firmware speaks version 2 "
        "only; use --firmware python for that variant"
    ]


def test_up_takes_the_firmware_only_with_emulate(cohesive: Callable[..., Outcome]) -> None:
    done = cohesive("up", "scenarios/paper.toml", "--clock", "lockstep", "--firmware", "c")
    assert done.code == 2
    assert done.err.splitlines() == ["cohesive up: error: --firmware c is for --emulate"]
