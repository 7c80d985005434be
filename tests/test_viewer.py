"""The viewer's pure parts: layout, strain colours, robot modes, the fleet state and how it
follows one trial after another, the series, the replay clock, frames and panel text, what the
live view says, the serving port; a replay read back from a recording; the help of view, record
and report; and a static check that only the networked modules touch Zenoh."""

from __future__ import annotations

import argparse
import contextlib
import io
import socket
from pathlib import Path
from types import ModuleType

import msgspec
import numpy as np
import pytest
import viser

from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import Health, RobotState, Snapshot, TwinStatus, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.viewer import scene
from cohesive.viewer.app import Viewer
from cohesive.viewer.commands import record, report, view
from cohesive.viewer.fleet import LOST_AFTER, FleetState, RobotStatus, starts_trial
from cohesive.viewer.frame import Options, compose
from cohesive.viewer.live import Watch
from cohesive.viewer.panels import HEALTH_ROWS, health_markdown, status_markdown
from cohesive.viewer.playback import Playback
from cohesive.viewer.recording import Recording
from cohesive.viewer.replay import Replay
from cohesive.viewer.scene import Mode, layout_of, row_layout
from cohesive.viewer.series import Series
from cohesive.viewer.serving import serving_port

PAPER = "scenarios/paper.toml"
VIEWER = Path(__file__).resolve().parent.parent / "viewer" / "src" / "cohesive" / "viewer"
F = "t"


def state(robot: str, step: int = 0, running: bool = True, fault: str = "") -> RobotState:
    zero = (0.0, 0.0, 0.0)
    return RobotState(
        robot=robot,
        step=step,
        time=0.0,
        position=zero,
        origin=zero,
        force=zero,
        velocity=zero,
        command_time=0.0,
        hold_after=0.03,
        law="dsr",
        running=running,
        fault=fault,
    )


def health(robot: str, jitter: float, fault: str = "") -> Health:
    return Health(
        robot=robot,
        steps=10,
        period_mean_ms=30.0,
        jitter_p50_ms=jitter / 2,
        jitter_p99_ms=jitter,
        overruns=1,
        sensing_age_p99_ms=2.5,
        dropped={},
        fault=fault,
    )


def snapshot(n: int, step: int, displacement: np.ndarray | None = None) -> Snapshot:
    positions = np.zeros((n, 3)) if displacement is None else displacement
    forces = np.tile([0.0, 0.1 * (step + 1), 0.0], (n, 1))
    return Snapshot(
        step=step,
        time=0.03 * step,
        positions=positions.astype("<f8").tobytes(),
        forces=forces.astype("<f8").tobytes(),
        deformation=0.001 * step,
        source=(0.0, 0.1, 0.0),
    )


def status(
    phase: str = "running",
    agents: tuple[str, ...] = ("r1", "r2"),
    virtual: tuple[str, ...] = ("r3", "r4"),
) -> TwinStatus:
    return TwinStatus(phase=phase, agents=list(agents), virtual=list(virtual), steps=0)  # type: ignore[arg-type]


# --- layout, strain, modes --------------------------------------------------------------


def test_the_paper_layout_has_its_homes_springs_and_leader() -> None:
    layout = layout_of(load_scenario(PAPER))
    assert layout.ids == ["r1", "r2", "r3", "r4"]
    assert layout.springs.tolist() == [[0, 1], [1, 2], [2, 3]]
    assert np.allclose(layout.rest, 0.3)
    assert layout.leaders.tolist() == [True, False, False, False]
    assert layout.spacing == pytest.approx(0.3)
    row = row_layout(3)
    assert not row.known
    assert row.homes[:, 0].tolist() == [0.0, 0.3, 0.6]
    assert row.springs.shape == (0, 2)


def test_strain_is_red_when_extended_blue_when_shortened_grey_at_rest() -> None:
    layout = layout_of(load_scenario(PAPER))
    moved = np.zeros((4, 3))
    moved[1, 0] = 0.03  # r1–r2 10 % longer, r2–r3 10 % shorter
    moved[3, 1] = 0.003  # r3–r4 sheared by 1 %
    strain = scene.strain(layout, moved)
    assert strain == pytest.approx([0.1, -0.1, 0.01])
    colours = scene.strain_colours(strain, full=0.05)
    stretched, compressed, sheared = colours.tolist()
    assert stretched == [220, 40, 40]
    assert compressed == [40, 90, 220]
    assert sheared[0] > 90 > sheared[1]  # a fifth of the way from dark grey to red
    assert scene.strain_colours(np.zeros(1), full=0.05).tolist() == [[90, 90, 90]]


def test_agents_show_their_own_mode_and_virtual_robots_the_twins_phase() -> None:
    layout = layout_of(load_scenario(PAPER))
    fleet = FleetState(layout)
    fleet.receive(keys.twin(F, "status"), encode(status("running")), 10.0)
    fleet.receive(keys.robot_state(F, "r1"), encode(state("r1")), 10.0)
    fleet.receive(keys.robot_state(F, "r2"), encode(state("r2", fault="stale force")), 10.0)
    assert fleet.robot_modes(10.1).tolist() == [
        Mode.RUNNING,
        Mode.FAULT,
        Mode.RUNNING,
        Mode.RUNNING,
    ]
    silent = 10.0 + LOST_AFTER + 0.1
    assert fleet.robot_modes(silent).tolist()[:2] == [Mode.LOST, Mode.LOST]
    fleet.receive(keys.twin(F, "status"), encode(status("done")), silent)
    quiet = [Mode.STOPPED, Mode.FAULT, Mode.STOPPED, Mode.STOPPED]  # a fault is its last word
    assert fleet.robot_modes(silent).tolist() == quiet
    fleet.presence("r1", up=False)
    assert fleet.robot_modes(silent)[0] == Mode.LOST
    fleet.presence("r1", up=True)
    fleet.receive(keys.twin(F, "status"), encode(status("failed")), silent)
    assert fleet.robot_modes(silent).tolist()[2:] == [Mode.FAULT, Mode.FAULT]


def test_malformed_and_misaddressed_messages_are_dropped() -> None:
    fleet = FleetState(layout_of(load_scenario(PAPER)))
    fleet.receive(keys.robot_state(F, "r1"), b"\x00junk", 1.0)
    fleet.receive(keys.robot_state(F, "r2"), encode(state("r1")), 1.0)  # r1's state on r2's key
    fleet.receive(keys.twin(F, "snapshot"), encode(snapshot(3, 0)), 1.0)  # 3 robots, not 4
    fleet.receive(keys.twin(F, "tick"), b"", 1.0)  # not shown, not decoded
    future = msgspec.structs.replace(state("r3"), v=2)
    fleet.receive(keys.robot_state(F, "r3"), encode(future), 1.0)  # another protocol version
    assert (fleet.received, fleet.dropped) == (5, 4)
    assert fleet.states == {}
    assert fleet.snapshot is None


def test_without_a_scenario_the_row_grows_to_the_snapshots() -> None:
    fleet = FleetState(row_layout(0))
    fleet.receive(keys.twin(F, "snapshot"), encode(snapshot(5, 0)), 1.0)
    assert fleet.layout.size == 5
    assert fleet.dropped == 0
    assert fleet.displacements is not None
    assert fleet.displacements.shape == (5, 3)


def test_without_a_scenario_the_scene_starts_empty_is_rebuilt_and_draws_arrows() -> None:
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner
        server = viser.ViserServer("127.0.0.1", 0, verbose=False)
    try:
        fleet = FleetState(row_layout(0))
        shown = Viewer(server, fleet, "no scenario")
        shown.show(0.0, panels=True)
        fleet.receive(keys.twin(F, "snapshot"), encode(snapshot(6, 0)), 1.0)
        shown.show(1.0, panels=True)
        assert shown.scene.layout.size == 6
        assert shown.scene.robots.batched_positions.shape == (6, 3)
        assert shown.frames == 2
        shown.options.forces = True  # the GUI checkbox
        shown.show(1.0, panels=False)
        assert shown.scene.arrows is not None
        assert shown.scene.arrows.points.shape == (6, 2, 3)
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


# --- one trial after another (live) ----------------------------------------------------


def _feed(fleet: FleetState, *messages: TwinStatus | Snapshot | RobotState) -> None:
    for message in messages:
        if isinstance(message, TwinStatus):
            key = keys.twin(F, "status")
        elif isinstance(message, Snapshot):
            key = keys.twin(F, "snapshot")
        else:
            key = keys.robot_state(F, message.robot)
        fleet.receive(key, encode(message), 1.0)


def test_a_twin_repeating_its_phase_is_one_trial_and_ready_again_is_the_next() -> None:
    phases = ("ready", "running", "done", "stopped", "failed")
    begins = {
        (before, after)
        for before in phases
        for after in phases
        if starts_trial(status(before), status(after))
    }
    assert begins == {
        ("running", "ready"),
        ("done", "ready"),
        ("stopped", "ready"),
        ("failed", "ready"),
        ("done", "running"),
        ("stopped", "running"),
        ("failed", "running"),
    }
    others = status("running", agents=("r1",), virtual=("r2", "r3", "r4"))
    assert starts_trial(status("running"), others)


def test_each_new_trial_clears_the_scene_and_plots_and_fits_its_robots() -> None:
    paper = layout_of(load_scenario(PAPER))
    fleet = FleetState(paper)
    assert fleet.trial == 0
    _feed(fleet, status("ready"), status("running"), *(snapshot(4, m) for m in range(10)))
    _feed(fleet, state("r1", 9), status("running"), status("done"))
    assert (fleet.trial, fleet.series.count, fleet.snapshot and fleet.snapshot.step) == (1, 10, 9)
    assert set(fleet.states) == {"r1"}

    _feed(fleet, status("ready"))  # the next `cohesive up` on the same fleet
    assert (fleet.trial, fleet.series.count, fleet.snapshot, fleet.states) == (2, 0, None, {})
    assert fleet.status is not None
    assert fleet.status.phase == "ready"
    _feed(fleet, status("running"), *(snapshot(4, m) for m in range(5)))
    assert (fleet.trial, fleet.series.count) == (2, 5)

    _feed(fleet, snapshot(4, 0))  # steps back to 0 with its status missed: a new trial too
    assert (fleet.trial, fleet.series.count, fleet.status) == (3, 1, None)
    _feed(fleet, status("running"))  # that trial's status, heard late
    assert (fleet.trial, fleet.series.count) == (3, 1)

    _feed(fleet, status("ready", agents=("a1",), virtual=("a2", "a3")))  # other robots
    assert fleet.trial == 4
    assert (fleet.layout.size, fleet.layout.known) == (3, False)
    text = status_markdown(fleet, fleet.robot_modes(1.0), "live")
    assert "trial 4 · phase **ready**" in text
    assert "**3 robots**" in text
    assert "this trial's robots are not those of scenario paper: robots in a row" in text
    _feed(fleet, snapshot(3, 0))
    assert fleet.displacements is not None
    assert fleet.displacements.shape == (3, 3)

    _feed(fleet, status("done", agents=("a1",), virtual=("a2", "a3")), status("ready"))
    assert fleet.trial == 5
    assert fleet.layout is paper
    assert "trial 5 · phase **ready**" in status_markdown(fleet, fleet.robot_modes(1.0), "live")


def test_without_a_scenario_a_trial_of_other_robots_gets_a_row_of_its_size() -> None:
    fleet = FleetState(row_layout(0))
    _feed(fleet, status("ready"))
    assert (fleet.trial, fleet.layout.size, fleet.mismatch) == (1, 4, "")
    _feed(fleet, status("done"), status("ready", agents=(), virtual=("v1", "v2")))
    assert (fleet.trial, fleet.layout.size) == (2, 2)


def test_the_live_view_says_it_waits_and_names_each_trial() -> None:
    said: list[str] = []
    watch = Watch("lab", "tcp/127.0.0.1:7447", said.append)
    fleet = FleetState(layout_of(load_scenario(PAPER)))
    waiting = "cohesive view: waiting for fleet 'lab' on tcp/127.0.0.1:7447 …"
    watch.update(fleet, linked=False)
    watch.update(fleet, linked=False)
    assert said == [waiting]
    assert fleet.waiting == "waiting for fleet 'lab' on tcp/127.0.0.1:7447 …"
    assert f"_{fleet.waiting}_" in status_markdown(fleet, fleet.robot_modes(1.0), "live")
    watch.update(fleet, linked=True)
    assert fleet.waiting == ""
    _feed(fleet, status("ready"))
    watch.update(fleet, linked=True)
    watch.update(fleet, linked=True)
    assert said[1:] == ["cohesive view: trial 1 of fleet 'lab': 4 robots, twin ready"]
    watch.update(fleet, linked=False)  # the trial's router went away
    _feed(fleet, status("done"), status("ready"))
    watch.update(fleet, linked=True)
    assert said[2:] == [waiting, "cohesive view: trial 2 of fleet 'lab': 4 robots, twin ready"]


# --- where it serves ----------------------------------------------------------------------


def test_a_given_port_that_is_taken_is_an_error_and_the_default_moves_on() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        with pytest.raises(UserError, match=rf"^--port: {busy} is in use on 127\.0\.0\.1"):
            serving_port("127.0.0.1", busy)
        port, note = serving_port("127.0.0.1", None, first=busy)
    assert port > busy
    assert note == f"port {busy} is in use; serving on {port}"
    assert serving_port("127.0.0.1", 0) == (0, "")
    with pytest.raises(UserError, match=r"^--port: 70000 is not a port"):
        serving_port("127.0.0.1", 70000)
    with pytest.raises(UserError, match=r"^--host: cannot serve on 1\.2\.3\.4"):
        serving_port("1.2.3.4", 0)
    with pytest.raises(UserError, match=r"^--host: 'no-such-host\.invalid' is not an address"):
        serving_port("no-such-host.invalid", None)


# --- help -----------------------------------------------------------------------------


def _flag_help(module: ModuleType) -> dict[str, str]:
    """Each flag's help text as ``cohesive CMD --help`` prints it (the CLI's formatter adds no
    default of its own)."""
    parser = argparse.ArgumentParser(formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(parser)
    return {
        action.option_strings[-1]: " ".join((action.help or "").split())
        for action in parser._actions
        if action.option_strings and action.dest != "help"
    }


@pytest.mark.parametrize(
    ("module", "defaults"),
    [
        (
            view,
            {
                "--replay": "none: watch live",
                "--port": "8080, or the next free port above it",
                "--host": "127.0.0.1",
                "--fleet": "default",
                "--connect": "tcp/127.0.0.1:7447",
            },
        ),
        (record, {"--out": "<fleet>-<date>-<time>.mcap", "--salvage": "none, record"}),
        (report, {"--out": "<FILE>-report beside the first FILE", "--json": "off"}),
    ],
)
def test_every_flag_states_its_real_default_once(
    module: ModuleType, defaults: dict[str, str]
) -> None:
    helps = _flag_help(module)
    for flag, text in helps.items():
        assert text.count("(default") == 1, f"{flag}: {text}"
    for flag, default in defaults.items():
        assert f"(default: {default}" in helps[flag], f"{flag}: {helps[flag]}"


# --- series and playback ----------------------------------------------------------------


def test_the_series_is_cut_at_a_time_and_thinned_keeping_the_last_row() -> None:
    series = Series()
    for step in range(2000):
        series.add(0.03 * step, 0.001 * step, np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]))
    rows = series.until(0.03 * 1499, points=100)
    assert len(rows) <= 100
    assert rows[-1, 0] == pytest.approx(0.03 * 1499)
    assert rows[-1, 2:].tolist() == [5.0, 2.5]  # max and mean ‖f‖
    assert len(series.until(-1.0, 100)) == 0


def test_playback_plays_pauses_seeks_and_stops_at_the_end() -> None:
    wall = [100.0]
    playback = Playback((0.0, 3.0), clock=lambda: wall[0])
    wall[0] += 1.0
    assert playback.state() == (1.0, True, 1.0)
    playback.set_speed(2.0)
    wall[0] += 0.5
    assert playback.state()[0] == pytest.approx(2.0)
    playback.pause()
    wall[0] += 5.0
    assert playback.state() == (2.0, False, 2.0)
    seeks = playback.seeks
    playback.seek(-4.0)
    assert playback.state()[0] == 0.0
    assert playback.seeks == seeks + 1
    playback.play()
    wall[0] += 10.0
    assert playback.state() == (3.0, False, 2.0)  # held at the end
    playback.play()  # from the start again
    assert playback.state()[:2] == (0.0, True)
    with pytest.raises(ValueError, match="speed"):
        playback.set_speed(0.0)


# --- frames and panels ------------------------------------------------------------------


def test_a_frame_places_robots_at_home_plus_displacement_with_arrows_on_request() -> None:
    layout = layout_of(load_scenario(PAPER))
    fleet = FleetState(layout)
    moved = np.tile([0.0, 0.2, 0.0], (4, 1))
    fleet.receive(keys.twin(F, "snapshot"), encode(snapshot(4, 1, moved)), 1.0)
    options = Options()
    frame = compose(fleet, 1.0, options)
    assert np.allclose(frame.positions, layout.homes + moved)
    assert frame.segments.shape == (3, 2, 3)
    assert frame.segment_colours.shape == (3, 2, 3)
    assert frame.arrows is None
    assert np.allclose(frame.sources, [[0.0, 0.1, 0.0]])  # r1's home + y_d
    assert frame.leaders.shape == (1, 3)
    options.forces = True
    frame = compose(fleet, 1.0, options)
    assert frame.arrows is not None
    lengths = np.linalg.norm(frame.arrows[:, 1] - frame.arrows[:, 0], axis=1)
    assert lengths.max() == pytest.approx(0.5 * 0.3)
    assert frame.arrow_scale == pytest.approx(0.15 / 0.2)


def test_the_panels_give_the_phase_the_counts_and_the_worst_robots_first() -> None:
    scenario_layout = layout_of(load_scenario(PAPER))
    fleet = FleetState(scenario_layout)
    fleet.receive(keys.twin(F, "status"), encode(status("running")), 1.0)
    fleet.receive(keys.twin(F, "snapshot"), encode(snapshot(4, 7)), 1.0)
    fleet.receive(keys.robot_state(F, "r1"), encode(state("r1")), 1.0)
    fleet.receive(keys.robot_state(F, "r2"), encode(state("r2", fault="stale force")), 1.0)
    fleet.receive(keys.robot_health(F, "r1"), encode(health("r1", 0.9)), 1.0)
    modes = fleet.robot_modes(1.0)
    text = status_markdown(fleet, modes, "paper")
    assert "phase **running**" in text
    assert "step 7" in text
    assert "**4 robots**: 3 running, 0 stopped, 1 fault, 0 lost" in text
    assert "leaders: r1" in text
    table = health_markdown(fleet, modes, 1.5).splitlines()
    assert table[2].startswith("| r2 | fault | 0.5 |")
    assert table[2].endswith("stale force |")
    assert table[3].startswith("| r1 | running | 0.5 | 0.90 | 2.50 | 1 |")

    many = FleetState(row_layout(0))
    for k in range(HEALTH_ROWS + 5):
        many.receive(keys.robot_health(F, f"a{k}"), encode(health(f"a{k}", float(k))), 1.0)
    rows = health_markdown(many, many.robot_modes(1.0), 1.0).splitlines()
    assert rows[2].startswith(f"| a{HEALTH_ROWS + 4} |")  # the worst jitter first
    assert rows[-1] == "… and 5 more reporting robots"


# --- replay -----------------------------------------------------------------------------


def test_a_replay_follows_the_clock_and_a_seek_rebuilds_the_state(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    text = Path(PAPER).read_text(encoding="utf-8")
    with path.open("xb") as output:
        recording = Recording(output, {"cohesive": {"fleet": F}, "scenario": {"text": text}})
        second = 1_000_000_000
        recording.write(keys.twin(F, "status"), encode(status("ready")), second, second)
        for step in range(100):
            at = 2 * second + step * second // 10  # 10 steps per second of log time
            recording.write(keys.twin(F, "snapshot"), encode(snapshot(4, step)), at, at)
            recording.write(keys.robot_state(F, "r1"), encode(state("r1", step)), at, at)
            if step == 1:
                recording.write(keys.twin(F, "status"), encode(status("running")), at, at)
        end = 2 * second + 100 * second // 10
        recording.write(keys.twin(F, "status"), encode(status("done")), end, end)
        recording.finish()
    wall = [0.0]
    with Replay(path) as replay:
        assert replay.fleet_name == F
        assert replay.layout.ids == ["r1", "r2", "r3", "r4"]
        assert replay.span == (0.0, pytest.approx(2.97))
        playback = Playback(replay.span, clock=lambda: wall[0], playing=False)
        fleet = replay.new_fleet()
        assert fleet.series.count == 100
        playback.seek(1.5)  # trial time 1.5 s = step 50
        replay.pump(fleet, playback)
        assert fleet.snapshot is not None
        assert fleet.snapshot.step == 50
        assert fleet.status is not None
        assert fleet.status.phase == "running"
        playback.play()
        wall[0] += 0.3
        replay.pump(fleet, playback)
        assert fleet.snapshot.step == 60
        heard = fleet.states["r1"].message
        assert isinstance(heard, RobotStatus)
        assert heard.step == 60
        playback.seek(0.0)
        replay.pump(fleet, playback)
        assert fleet.snapshot.step == 0
        assert fleet.status.phase == "ready"
        playback.seek(100.0)
        now = replay.pump(fleet, playback)
        assert fleet.snapshot.step == 99
        assert fleet.status.phase == "done"
        assert now == pytest.approx(end / 1e9)


# --- observation only -------------------------------------------------------------------

NETWORKED = ("live.py", "commands/view.py")
"""The viewer's only modules that hold a Zenoh session. That they only subscribe is shown by the
spy of test_viewer_live.py, which sees what the viewer publishes, queries or announces while a
trial runs (a scan of attribute names proved nothing: an alias or getattr escaped it)."""


def test_no_other_viewer_module_touches_the_network() -> None:
    # These subscribe only, as test_recorder and test_foxglove_bridge check.
    observers = {"recorder.py", "commands/record.py", "foxglove_bridge.py", "commands/foxglove.py"}
    for module in sorted(VIEWER.rglob("*.py")):
        name = module.relative_to(VIEWER).as_posix()
        if name in NETWORKED or name in observers:
            continue
        text = module.read_text(encoding="utf-8")
        assert "zenoh" not in text, name
        assert "open_session" not in text, name
