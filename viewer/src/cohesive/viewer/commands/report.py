"""Report on a recorded trial, or compare two: the baseline against cohesive DSR (Table I).

Reads an MCAP file of `cohesive record` (a cut-off one too: what is whole on disk). Prints the
max deformation D̄ [m], the max force f̄ [N], the 2 % settling time [s] and the max speed [m/s],
computed as `cohesive sim` computes them, so a lockstep recording gives the simulator's numbers;
per robot its largest force, loop jitter and sensing age (from its health reports); and what was
lost: snapshot steps missing from the file, and messages dropped as malformed or refused. The
window runs from the goal (the step before the virtual source moves) to the last snapshot.

With two recordings, one must be of each law (the law the robots' states report, else the
recorded scenario's) and the reductions are printed. PNG figures go into --out DIR: the force on
each robot (a panel per recording), the deformation D, the trajectory y_d and the positions.

With --robot-logs DIR instead of recordings, the same metrics come from the robots' own
black-box logs (cohesive agent --log-dir, cohesive up --robot-logs), gathered from the robots
into DIR: each robot where its commands took it, and the springs' forces there, on one time
line (one machine: its monotonic clock; several: each robot's clock mapped onto its machine's
Unix clock, which NTP keeps in step), from the leader's goal to the robots' stop or for
--duration. A trial begins with the robots' opening goal; the latest trial in DIR is taken
unless --trial names another, and the report says which. Per robot: its largest force reading,
loop jitter, overruns, faults, refused commands and what its log dropped. No figures.

examples:
  cohesive report trial.mcap
  cohesive report baseline.mcap dsr.mcap --out figures --json
  cohesive report --robot-logs robot-logs --json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.cli.flags import positive

if TYPE_CHECKING:
    from cohesive.viewer.report import RobotReport, TrialReport
    from cohesive.viewer.robot_log_report import RobotLogReport


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive report``."""
    parser.add_argument(
        "files",
        nargs="*",
        metavar="FILE.mcap",
        help="a recording of `cohesive record`; two (one of each law) are compared",
    )
    parser.add_argument(
        "--robot-logs",
        metavar="DIR",
        help="instead of recordings: the robots' black-box logs gathered into DIR (default: none)",
    )
    parser.add_argument(
        "--trial",
        metavar="TIME",
        help="--robot-logs: the trial to report, named by its opening goal's UTC time as the "
        "report prints it (default: the latest in DIR)",
    )
    parser.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help="--robot-logs: measure S seconds from the goal [s] (default: to the trial's end, "
        "the robots' stop)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="folder for the figures (default: <FILE>-report beside the first FILE)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object (default: off, text tables)"
    )


def default_folder(first: Path) -> Path:
    """run.mcap → run-report/ beside it."""
    return first.with_name(f"{first.name.removesuffix('.mcap')}-report")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive report``; returns the exit code."""
    import json

    from cohesive.protocols.errors import UserError
    from cohesive.twin.table import comparison
    from cohesive.viewer.recorded import read_recording
    from cohesive.viewer.report import analyse, baseline_and_dsr
    from cohesive.viewer.report_plots import write_figures

    if args.robot_logs is not None:
        if args.files:
            raise UserError("FILE: give recordings or --robot-logs DIR, not both")
        return _robot_logs(Path(args.robot_logs), args.trial, args.duration, args.json, out)
    for flag, value in (("--trial", args.trial), ("--duration", args.duration)):
        if value is not None:
            raise UserError(f"{flag}: it is for --robot-logs DIR; give --robot-logs too")
    if not args.files:
        raise UserError("FILE: give a recording (or two), or --robot-logs DIR")
    if len(args.files) > 2:
        raise UserError(
            f"FILE: {len(args.files)} recordings given; give one, or two (one of each law)"
        )
    paths = [Path(name) for name in args.files]
    reports = [analyse(read_recording(path)) for path in paths]
    if len(reports) == 2:
        reports = list(baseline_and_dsr(reports))
    folder = Path(args.out) if args.out else default_folder(paths[0])
    try:
        folder.mkdir(parents=True, exist_ok=True)
        figures = write_figures(reports, folder)
    except OSError as exc:
        raise UserError(f"--out: cannot write figures into {folder}: {exc.strerror}") from None
    summaries = [report.summary() for report in reports]
    if args.json:
        payload = comparison(*summaries) if len(summaries) == 2 else summaries[0]
        json.dump({**payload, "figures": figures}, out)
        out.write("\n")
    else:
        out.write(_text(reports, summaries, figures))
    return 0


def _robot_logs(
    folder: Path, trial: str | None, duration: float | None, as_json: bool, out: TextIO
) -> int:
    """Report one trial from the robots' logs under ``folder``."""
    import json

    from cohesive.viewer.robot_log_report import analyse_logs

    report = analyse_logs(folder, trial, duration)
    if as_json:
        json.dump(report.summary(), out)
        out.write("\n")
    else:
        out.write(_logs_text(report, trial is None))
    return 0


def _logs_text(report: RobotLogReport, latest: bool) -> str:
    from cohesive.twin.table import text_table

    which = f"the latest of {len(report.trials)} in the folder" if latest else "as --trial says"
    lines = [
        f"{report.folder}: trial {report.trial} ({which}), scenario {report.scenario}, law "
        f"{report.measured.law or 'unknown'} (from {report.law_from}); {report.measured.steps} "
        f"steps of {report.dt:g} s",
        f"  clocks: {report.alignment}",
    ]
    if report.missing:
        lines.append(f"  no log from {', '.join(report.missing)}: the metrics leave them out")
    lines += ["", text_table([report.measured.summary()]).rstrip("\n"), ""]
    lines.append(
        f"  {'robot':10}{'host':>12}{'states':>8}{'reading [N]':>14}{'jitter p99 [ms]':>17}"
        f"{'overruns':>10}{'log drops':>11}  faults, refusals, cut files"
    )
    for robot in report.robots:
        notes = [*robot.faults, *(f"refused: {r}" for r in robot.refused), *robot.cut]
        lines.append(
            f"  {robot.id:10}{robot.host:>12}{robot.states:>8}"
            f"{_cell(robot.max_force_reading_n, 6):>14}{_cell(robot.loop_jitter_p99_ms, 3):>17}"
            f"{'—' if robot.overruns is None else robot.overruns:>10}{robot.log_dropped:>11}"
            f"  {'; '.join(notes) or '—'}"
        )
    if len(report.trials) > 1:
        lines += ["", f"trials in the folder: {', '.join(report.trials)}"]
    return "\n".join(lines) + "\n"


def _text(
    reports: list[TrialReport], summaries: list[dict[str, Any]], figures: dict[str, str]
) -> str:
    from cohesive.twin.table import text_table

    lines = [_heading(report) for report in reports]
    lines += ["", text_table(summaries).rstrip("\n")]
    for report in reports:
        lines += ["", f"{Path(report.file).name}:", *_robot_table(report.robots), _losses(report)]
        if not report.complete:
            lines.append(f"  cut off, so this covers what was whole on disk: {report.stopped}")
    folder = Path(next(iter(figures.values()))).parent
    lines += ["", f"figures in {folder}: {', '.join(figures)}"]
    return "\n".join(lines) + "\n"


def _heading(report: TrialReport) -> str:
    scenario = f"scenario {report.scenario}" if report.scenario else "no scenario recorded"
    twin = f"; twin {report.twin_phase}" if report.twin_phase else ""
    if report.twin_reason:
        twin += f" ({report.twin_reason})"
    if report.cut_short:
        twin = (
            f"; cut short: the twin was running at step {report.first_step + report.steps} "
            f"of {report.twin_steps} when it was stopped"
            + (f" ({report.twin_reason})" if report.twin_reason else "")
        )
    return (
        f"{report.file}: {scenario}, law {report.law or 'unknown'} (from {report.law_from}); "
        f"{report.steps} steps of {report.dt:g} s from step {report.first_step}{twin}"
    )


def _cell(value: float | None, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _robot_table(robots: list[RobotReport]) -> list[str]:
    lines = [
        f"  {'robot':10}{'force [N]':>12}{'reading [N]':>16}{'jitter p99 [ms]':>17}"
        f"{'sensing p99 [ms]':>18}{'overruns':>10}{'dropped':>9}"
    ]
    for robot in robots:
        lines.append(
            f"  {robot.id:10}{_cell(robot.max_force_n, 6):>12}"
            f"{_cell(robot.max_force_reading_n, 6):>16}{_cell(robot.loop_jitter_p99_ms, 3):>17}"
            f"{_cell(robot.sensing_age_p99_ms, 3):>18}"
            f"{'—' if robot.overruns is None else robot.overruns:>10}"
            f"{sum(robot.dropped.values()):>9}"
        )
    return lines


def _losses(report: TrialReport) -> str:
    missing = "no snapshot steps missing"
    if report.snapshots_missing:
        missing = (
            f"{report.snapshots_missing} snapshot steps missing "
            f"(first: step {report.first_missing_step})"
        )
    dropped = [
        f"{source} {sum(counts.values())} ({', '.join(f'{k} {v}' for k, v in counts.items())})"
        for source, counts in report.dropped.items()
        if sum(counts.values())
    ]
    return f"  lost: {missing}; dropped as malformed or refused: {'; '.join(dropped) or 'none'}"
