"""deploy/check_wheels.py against the real package index: the robot side (cohesive-protocols,
cohesive-agent and everything they need) installs from binary wheels alone for linux aarch64
(manylinux_2_28) under Python 3.11 and 3.13; each wheel's tags are ones that platform accepts
(packaging.tags computes them, not the script), every dependency the two pyproject files declare
is installed and none of the operator side's packages is; a requirement that exists only as
source fails the check. Needs the network (CI has it)."""

from __future__ import annotations

import io
import re
import subprocess
import sys
import tarfile
import tomllib
from pathlib import Path

import pytest
from packaging.tags import Tag, compatible_tags, cpython_tags, parse_tag

SCRIPT = "deploy/check_wheels.py"
PYPROJECTS = ("protocols/pyproject.toml", "agent/pyproject.toml")
TIMEOUT = 300.0
PLATFORMS = [f"manylinux_2_{minor}_aarch64" for minor in range(28, 16, -1)] + [
    "manylinux2014_aarch64"
]
"""What a manylinux_2_28 aarch64 system accepts (PEP 600: glibc 2.28 and older)."""


def _accepted(python: str) -> set[Tag]:
    """Every wheel tag CPython ``python`` ("3.11") on PLATFORMS installs."""
    version = (int(python.split(".")[0]), int(python.split(".")[1]))
    return set(cpython_tags(version, platforms=PLATFORMS)) | set(
        compatible_tags(version, platforms=PLATFORMS)
    )


def _declared() -> set[str]:
    """The third-party dependencies the robot side's pyproject files declare."""
    names = set()
    for path in PYPROJECTS:
        for requirement in tomllib.loads(Path(path).read_text())["project"]["dependencies"]:
            names.add(re.split(r"[<>=!~ \[;]", requirement, maxsplit=1)[0].lower())
    return names - {"cohesive-protocols"}


def _check(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, SCRIPT, *argv], capture_output=True, text=True, timeout=TIMEOUT
    )


@pytest.mark.slow
def test_the_robot_side_installs_from_aarch64_wheels_alone() -> None:
    done = _check()
    assert done.returncode == 0, done.stdout + done.stderr
    headers = [line for line in done.stdout.splitlines() if not line.startswith("  ")]
    assert [line.split(":")[0] for line in headers] == [
        "aarch64-manylinux_2_28, Python 3.11",
        "aarch64-manylinux_2_28, Python 3.13",
    ]
    for block in done.stdout.split("aarch64-manylinux_2_28, Python ")[1:]:
        python, *wheels = block.strip().splitlines()
        accepted = _accepted(python.split(":")[0])
        names = set()
        for wheel in wheels:
            name, _, *tags = wheel.split()
            names.add(name)
            assert set().union(*map(parse_tag, tags)) & accepted, (python, wheel)
        assert _declared() | {"cohesive-agent", "cohesive-protocols"} <= names, (python, names)
        assert not names & {"viser", "matplotlib", "scipy", "cohesive-twin", "cohesive-viewer"}


def _source_only(folder: Path) -> Path:
    """A source distribution (no wheel anywhere) of a tiny package."""
    path = folder / "cohesive_source_only-1.0.tar.gz"
    files = {
        "pyproject.toml": '[project]\nname = "cohesive-source-only"\nversion = "1.0"\n',
        "PKG-INFO": "Metadata-Version: 2.1\nName: cohesive-source-only\nVersion: 1.0\n",
    }
    with tarfile.open(path, "w:gz") as archive:
        for name, text in files.items():
            data = text.encode()
            info = tarfile.TarInfo(f"cohesive_source_only-1.0/{name}")
            info.size = len(data)
            archive.addfile(info, io.BytesIO(data))
    return path


@pytest.mark.slow
def test_a_dependency_without_a_wheel_fails_the_check(tmp_path: Path) -> None:
    source = _source_only(tmp_path)
    done = _check("--python", "3.11", f"cohesive-source-only @ {source.as_uri()}")
    assert done.returncode == 1
    assert done.stdout.startswith(
        "aarch64-manylinux_2_28, Python 3.11: FAILED, not everything has a wheel:"
    ), done.stdout
    assert "Building source distributions is disabled" in done.stdout, done.stdout
    assert "cohesive-source-only" in done.stdout
