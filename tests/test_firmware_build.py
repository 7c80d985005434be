"""How `cohesive emulate --firmware c` gets the C firmware's shared library: built on first use
into the cache folder (XDG_CACHE_HOME/cohesive/firmware), found there the next time, and without
a compiler one line saying what to install, exit code 2."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from cohesive.twin.emulation.native_build import LIBRARY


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
