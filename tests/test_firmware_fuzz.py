"""The C decoder and firmware core fuzzed under AddressSanitizer and UndefinedBehaviorSanitizer
(firmware/tests/fuzz.c, gcc -fsanitize=address,undefined): a million random, truncated,
bit-flipped and spliced inputs, each decoded or rejected, with no sanitizer report and no
finding (a decoded frame that does not encode back to itself, a valid frame rejected, a frame
from the core that does not decode, a drive that is not finite or above the limit)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from tests.firmware_c import build

INPUTS = 1_000_000


def test_a_million_inputs_give_no_sanitizer_report_and_no_finding(tmp_path: Path) -> None:
    program = build(
        tmp_path / "fuzz",
        ["tests/fuzz.c", "cohesive_link.c", "cohesive_fw.c"],
        "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
    )  # fmt: skip
    done = subprocess.run(
        [str(program), str(INPUTS), "20261221"], capture_output=True, text=True, timeout=120
    )
    print(done.stdout.strip())
    assert done.stderr == ""
    assert done.returncode == 0
    found = re.fullmatch(
        r"fuzz: (\d+) inputs, (\d+) decoded, (\d+) rejected, \d+ bad frames counted by the "
        r"core, (\d+) findings",
        done.stdout.strip(),
    )
    assert found, done.stdout
    inputs, decoded, rejected, findings = map(int, found.groups())
    assert inputs >= INPUTS
    assert decoded > 10_000  # both outcomes exercised
    assert rejected > 10_000
    assert findings == 0
