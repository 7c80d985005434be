"""Builds the reference firmware's shared library (firmware/ of the repository) for the emulator.

On first use, with the system's C compiler (``$CC``, else ``cc``), into a folder of the user's
cache named by a hash of the sources and the flags: ``$XDG_CACHE_HOME/cohesive/firmware/<hash>``
(default ``~/.cache/cohesive/firmware/<hash>``). Later runs load it from there; a change to any
source builds a new one. ``make -C firmware shared`` builds the same library by hand. Without a
compiler, ``FirmwareBuildError`` says in one line what to install.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from cohesive.protocols.errors import UserError

SOURCE_DIR = Path(__file__).resolve().parents[5] / "firmware"
"""The repository's firmware/ folder (the twin runs from its checkout)."""
SOURCES = ("cohesive_link.c", "cohesive_fw.c", "cohesive_sil.c")
HEADERS = ("cohesive_link.h", "cohesive_fw.h")
FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pedantic",
         "-Wshadow", "-Wconversion", "-Wdouble-promotion")  # fmt: skip
"""firmware/Makefile's: the core builds clean of implicit conversions and double promotion."""
LIBRARY = "libcohesive_fw.so"


class FirmwareBuildError(UserError):
    """The shared library cannot be built: no compiler, no sources, or a compile error."""


def cache_root() -> Path:
    """Where built libraries go: $XDG_CACHE_HOME/cohesive/firmware, or ~/.cache/…"""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cohesive" / "firmware"


def compiler() -> str:
    """The C compiler to use ($CC, else cc); FirmwareBuildError naming what to install."""
    name = os.environ.get("CC", "cc")
    found = shutil.which(name)
    if found is None:
        raise FirmwareBuildError(
            f"--firmware c builds the C firmware with {name!r}, which is not installed: install "
            "a C compiler (Debian/Ubuntu: apt-get install gcc), or use --firmware python"
        )
    return found


def library() -> Path:
    """The shared library's path, built first when the cache lacks it."""
    files = [SOURCE_DIR / name for name in (*SOURCES, *HEADERS)]
    missing = [str(path) for path in files if not path.is_file()]
    if missing:
        raise FirmwareBuildError(f"the C firmware's sources are missing: {', '.join(missing)}")
    digest = hashlib.sha256(" ".join(FLAGS).encode())
    for path in files:
        digest.update(path.read_bytes())
    target = cache_root() / digest.hexdigest()[:16] / LIBRARY
    if target.is_file():
        return target
    cc = compiler()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        built = Path(scratch) / LIBRARY
        sources = [str(SOURCE_DIR / name) for name in SOURCES]
        done = subprocess.run(
            [cc, *FLAGS, "-o", str(built), *sources, "-lm"], capture_output=True, text=True
        )
        if done.returncode != 0:
            first = (done.stderr.strip().splitlines() or ["no output"])[0]
            raise FirmwareBuildError(f"building the C firmware with {cc} failed: {first}")
        built.replace(target)  # atomic: a concurrent build finds a whole library or none
    return target
