"""Flash and RAM of the reference firmware's core built for a Cortex-M4F (firmware/, `make m4`):
arm-none-eabi-size of each object, the static RAM one robot's firmware takes (a ``cfw_runner``)
and the deepest stack of its main loop (from gcc's -fcallgraph-info=su), against the aims of
8 KiB of flash and 1 KiB of RAM.

    uv run python bench/firmware_size.py [--json]

Needs make and Debian's gcc-arm-none-eabi (.ci/run installs them).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
OBJECTS = ("cohesive_link", "cohesive_fw", "cohesive_run")
FLASH_AIM = 8 * 1024
"""Bytes of flash the core should fit in."""
RAM_AIM = 1024
"""Bytes of RAM (static and stack) the core should fit in."""
ENTRY = "cfw_poll"
"""The main loop's function: the root of the deepest stack."""


def _run(argv: list[str]) -> str:
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"firmware_size: {' '.join(argv)} failed: {done.stderr.strip()}")
    return done.stdout


def _static_ram(build: Path) -> int:
    """Bytes of a ``cfw_runner`` (the firmware's whole state), as the M4 compiler lays it out."""
    snippet = build / "state.c"
    snippet.write_text('#include "cohesive_run.h"\ncfw_runner cohesive_runner;\n')
    obj = build / "state.o"
    _run(["arm-none-eabi-gcc", "-std=c99", "-mcpu=cortex-m4", "-mthumb", "-Os", "-fno-common",
          f"-I{FIRMWARE}", "-c", str(snippet), "-o", str(obj)])  # fmt: skip
    _, _, bss = map(int, _run(["arm-none-eabi-size", str(obj)]).splitlines()[1].split()[:3])
    return bss


def _deepest_stack(build: Path) -> int:
    """Bytes of the deepest call chain from ENTRY, from the objects' call graphs."""
    usage: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    for name in OBJECTS:
        text = (build / "m4" / f"{name}.ci").read_text()
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]+)"', text):
            found = re.search(r"(\d+) bytes", label)
            if found:
                usage[title.rsplit(":", 1)[-1]] = int(found.group(1))
        for source, target in re.findall(r'sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            calls.setdefault(source.rsplit(":", 1)[-1], set()).add(target.rsplit(":", 1)[-1])

    def depth(function: str, seen: frozenset[str]) -> int:
        below = [depth(f, seen | {f}) for f in calls.get(function, ()) if f not in seen]
        return usage.get(function, 0) + max(below, default=0)

    return depth(ENTRY, frozenset({ENTRY}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="one JSON object, for scripts")
    args = parser.parse_args()
    for tool in ("make", "arm-none-eabi-gcc", "arm-none-eabi-size"):
        if shutil.which(tool) is None:
            sys.exit(f"firmware_size: {tool} is not installed (Debian: apt-get install make "
                     "gcc-arm-none-eabi)")  # fmt: skip
    with tempfile.TemporaryDirectory() as scratch:
        build = Path(scratch)
        _run(["make", "-s", "-C", str(FIRMWARE), "m4", f"BUILD={build}"])
        objects = [str(build / "m4" / f"{name}.o") for name in OBJECTS]
        table = _run(["arm-none-eabi-size", "-t", *objects])
        text, data, bss = map(int, table.splitlines()[-1].split()[:3])
        state = _static_ram(build)
        stack = _deepest_stack(build)
    flash, ram = text + data, data + bss + state + stack
    if args.json:
        print(json.dumps({"flash": flash, "static_ram": data + bss + state, "stack": stack,
                          "ram": ram, "flash_aim": FLASH_AIM, "ram_aim": RAM_AIM}))  # fmt: skip
        return
    print(table.rstrip().replace(str(build) + "/m4/", ""))
    print(f"flash: {flash} B of the {FLASH_AIM} B aim ({flash / FLASH_AIM:.0%})")
    print(
        f"RAM: {data + bss + state} B static (a cfw_runner: {state} B) + {stack} B deepest "
        f"stack ({ENTRY}) = {ram} B of the {RAM_AIM} B aim ({ram / RAM_AIM:.0%})"
    )


if __name__ == "__main__":
    main()
