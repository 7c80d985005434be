"""The paper's Table I: the baseline law against the cohesive DSR law, with the reductions.

Works on trial summaries, the JSON objects of ``cohesive sim --json`` (keys ``law``,
``max_deformation_m`` [m], ``max_force_n`` [N], ``settling_time_s`` [s] or None,
``max_speed_m_s`` [m/s]), so simulated and recorded trials print the same table.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Mapping, Sequence
from typing import Any

Summary = Mapping[str, Any]

COLUMN_NAMES = {"baseline": "baseline", "dsr": "cohesive DSR"}
PAPER_TABLE_I = {"max_force_n": (0.146, 0.014), "max_deformation_m": (0.05824, 0.00563)}
"""The paper's simulated Table I (without DSR, with cohesive DSR), in SI units."""


def reduction(before: float, after: float) -> float | None:
    """1 − after/before (0.9 is a 90 % reduction); None when ``before`` is not positive."""
    return 1.0 - after / before if before > 0.0 else None


def comparison(baseline: Summary, dsr: Summary) -> dict[str, Any]:
    """The JSON object of ``cohesive sim --compare --json``: both summaries and the reductions."""
    return {
        "baseline": dict(baseline),
        "dsr": dict(dsr),
        "reduction": {
            "max_deformation": reduction(baseline["max_deformation_m"], dsr["max_deformation_m"]),
            "max_force": reduction(baseline["max_force_n"], dsr["max_force_n"]),
        },
    }


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _seconds(value: float | None) -> str:
    return "not settled" if value is None else f"{value:.2f}"


def _rows(summaries: Sequence[Summary]) -> list[tuple[str, list[str]]]:
    rows = [
        ("max deformation D̄ [m]", [f"{s['max_deformation_m']:.6f}" for s in summaries]),
        ("max force f̄ [N]", [f"{s['max_force_n']:.6f}" for s in summaries]),
        ("settling time (2 %) [s]", [_seconds(s["settling_time_s"]) for s in summaries]),
        ("max speed [m/s]", [f"{s['max_speed_m_s']:.5f}" for s in summaries]),
    ]
    if len(summaries) == 2:
        cuts = comparison(*summaries)["reduction"]
        rows[0][1].append(_percent(cuts["max_deformation"]))
        rows[1][1].append(_percent(cuts["max_force"]))
    return rows


def display_width(text: str) -> int:
    """Columns ``text`` takes on a terminal: combining marks (the bar of D̄) take none."""
    return sum(not unicodedata.combining(c) for c in text)


def pad(text: str, width: int) -> str:
    """``text`` left-aligned in ``width`` terminal columns."""
    return text + " " * max(width - display_width(text), 0)


def text_table(summaries: Sequence[Summary]) -> str:
    """One column per summary; with two (baseline, DSR), a reduction column too."""
    header = pad("", 26) + "".join(f"{COLUMN_NAMES.get(s['law'], s['law']):>15}" for s in summaries)
    if len(summaries) == 2:
        header += f"{'reduction':>12}"
    widths = [15] * len(summaries) + [12]
    lines = [header]
    for label, cells in _rows(summaries):
        lines.append(
            pad(label, 26) + "".join(f"{c:>{w}}" for c, w in zip(cells, widths, strict=False))
        )
    return "\n".join(lines) + "\n"


def markdown_table(baseline: Summary, dsr: Summary) -> str:
    """Table I as Markdown, with the paper's simulated values beside D̄ and f̄."""
    paper = {
        "max deformation D̄ [m]": PAPER_TABLE_I["max_deformation_m"],
        "max force f̄ [N]": PAPER_TABLE_I["max_force_n"],
    }
    lines = [
        "| | without DSR | cohesive DSR | reduction | paper (without / with DSR) |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for label, cells in _rows([baseline, dsr]):
        values = paper.get(label)
        quoted = "" if values is None else f"{values[0]:g} / {values[1]:g}"
        lines.append(
            f"| {label} | " + " | ".join([*cells, *[""] * (3 - len(cells))]) + f" | {quoted} |"
        )
    return "\n".join(lines) + "\n"
