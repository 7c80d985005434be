"""Check that the robot side installs on a 64-bit Raspberry Pi from binary wheels alone.

Builds the wheels of cohesive-protocols and cohesive-agent (pure Python), then has uv install
them, with everything they need, from the package index for linux aarch64 (manylinux_2_28) under
each Python version into a scratch folder, with building from source forbidden (``uv pip
compile`` would not do: it reads a source distribution's static metadata without building it,
and so passes one). It fails when any dependency has no such wheel, or when the closure pulls in
a package that belongs to the operator's side (viser, matplotlib, scipy), and prints each wheel
installed with its tags. It needs the network and uv::

    uv run python deploy/check_wheels.py
    uv run python deploy/check_wheels.py --python 3.12 'extra-package==1.0'

Exit code 0 when every check passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cohesive-protocols", "cohesive-agent")
"""The robot side: what a robot's computer installs."""
PLATFORM = "aarch64-manylinux_2_28"
PYTHONS = ("3.11", "3.13")
"""Raspberry Pi OS bookworm has 3.11; 3.13 is the newest the project supports there."""
OPERATOR_SIDE = frozenset({"viser", "matplotlib", "scipy"})
"""Packages the robot side must never pull in."""


def build_wheels(uv: str, folder: Path) -> list[Path]:
    """The robot side's wheels, built into ``folder``."""
    for package in PACKAGES:
        subprocess.run(
            [uv, "build", "--package", package, "--wheel", "--out-dir", str(folder), "--quiet"],
            cwd=ROOT,
            check=True,
        )
    return sorted(folder.glob("*.whl"))


def install(
    uv: str, requirements: Path, platform: str, python: str, target: Path
) -> tuple[list[tuple[str, str, str]], str]:
    """Install ``requirements`` for ``platform`` under ``python`` into the folder ``target``
    from wheels only; returns what was installed, (name, version, wheel tags) each, or ([],
    uv's error)."""
    done = subprocess.run(
        [uv, "pip", "install", "--requirements", str(requirements), "--target", str(target),
         "--python-platform", platform, "--python-version", python, "--only-binary", ":all:",
         "--no-compile-bytecode", "--quiet"],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    if done.returncode != 0:
        return [], done.stderr.strip()
    installed = []
    for info in sorted(target.glob("*.dist-info")):
        name, version = info.name.removesuffix(".dist-info").rsplit("-", 1)
        tags = [
            line.split(":", 1)[1].strip()
            for line in (info / "WHEEL").read_text().splitlines()
            if line.startswith("Tag:")
        ]
        installed.append((name.lower().replace("_", "-"), version, " ".join(tags)))
    return installed, ""


def check(platform: str, pythons: Sequence[str], extra: Sequence[str]) -> bool:
    """Print what each Python version gets (and uv's reason on failure); True when all pass."""
    uv = os.environ.get("UV") or shutil.which("uv")
    if uv is None:
        print("check_wheels: uv is not installed (python3 -m pip install uv)", file=sys.stderr)
        return False
    ok = True
    with tempfile.TemporaryDirectory(prefix="cohesive-wheels-") as name:
        folder = Path(name)
        wheels = build_wheels(uv, folder)
        requirements = folder / "robot.in"
        lines = [
            f"{wheel.name.split('-')[0].replace('_', '-')} @ {wheel.as_uri()}" for wheel in wheels
        ]
        requirements.write_text("\n".join([*lines, *extra]) + "\n")
        for python in pythons:
            installed, error = install(uv, requirements, platform, python, folder / python)
            if error:
                ok = False
                print(f"{platform}, Python {python}: FAILED, not everything has a wheel:\n{error}")
                continue
            heavy = sorted(OPERATOR_SIDE & {package for package, _, _ in installed})
            if heavy:
                ok = False
                print(f"{platform}, Python {python}: FAILED, pulls in {', '.join(heavy)}")
                continue
            print(f"{platform}, Python {python}: installs from {len(installed)} wheels")
            for package, version, tags in installed:
                print(f"  {package} {version} {tags}")
    return ok


def main(argv: Sequence[str] | None = None) -> int:
    """Run the check; the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("requirement", nargs="*", help="also require these (pip requirement lines)")
    parser.add_argument("--platform", default=PLATFORM, help=f"uv's --python-platform ({PLATFORM})")
    parser.add_argument(
        "--python", action="append", help=f"a Python version, repeatable ({', '.join(PYTHONS)})"
    )
    args = parser.parse_args(argv)
    return 0 if check(args.platform, args.python or PYTHONS, args.requirement) else 1


if __name__ == "__main__":
    sys.exit(main())
