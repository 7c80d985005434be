"""The robots' speed limit (the scenario's hardware.max_speed): soft and virtual robots obey it
in a trial, goals whose virtual source would need more are refused with the number, and a
real-time trial's speed is measured over a span that the snapshots' restated positions do not
dominate."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cohesive.agent.trajectory import filtered_step
from cohesive.agent.validation import goal_problem
from cohesive.protocols.messages import Command, Snapshot
from cohesive.protocols.scenario import load_scenario, source_peak_speed
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from tests.conftest import PAPER
from tests.reference import dense_matrices, filtered_step_closed_form, pairwise_deformation
from tests.runtime import free_endpoint, launch
from tests.test_operator import _cohesive, _router, _run

SCENARIO = load_scenario(PAPER)
LIMIT = SCENARIO.hardware.max_speed


def _peak_by_iterating(distance: float, cutoff: float, dt: float) -> float:
    """The largest per-step motion of Eq. 16 over δt, from its closed form over many steps."""
    y_d = filtered_step_closed_form(np.array([distance, 0.0, 0.0]), cutoff, dt, 5000)
    return float(np.max(np.abs(np.diff(y_d[:, 0])))) / dt


@pytest.mark.parametrize(
    ("cutoff", "dt"), [(0.1, 0.03), (0.7, 0.05), (2.0, 0.5), (30.0, 0.1), (100.0, 0.03)]
)
def test_the_source_peak_speed_is_the_filters_largest_step(cutoff: float, dt: float) -> None:
    # ω_c δt from 0.003 to 3: the second step is the largest below 2, the first above.
    assert source_peak_speed(0.7, cutoff, dt) == pytest.approx(
        _peak_by_iterating(0.7, cutoff, dt), rel=1e-12
    )


FAST_GOAL = (0.0, -9.99, 0.0)


@pytest.mark.parametrize(
    ("goal", "previous", "needed"),
    [
        ((0.0, 0.5, 0.0), (0.0, 0.0, 0.0), None),  # the paper's step: 0.0499 m/s
        (FAST_GOAL, (0.0, 0.0, 0.0), 9.99),
        ((0.0, 1.0, 0.0), (0.0, 0.0, 0.0), 1.0),
        ((0.0, 1.0, 0.0), (0.0, 0.5, 0.0), None),  # measured from the last goal
        ((0.3, 0.4, 0.0), (0.0, 0.0, 0.0), None),  # 0.5 m along a diagonal
        ((0.3, 0.41, 0.0), (0.0, 0.0, 0.0), math.hypot(0.3, 0.41)),
    ],
)
def test_a_goal_needing_a_faster_source_is_refused_with_the_number(
    goal: tuple[float, float, float],
    previous: tuple[float, float, float],
    needed: float | None,
) -> None:
    problem = goal_problem(Command(kind="goal", goal=goal), SCENARIO, previous)
    if needed is None:
        assert problem == ""
        return
    speed = _peak_by_iterating(needed, SCENARIO.trajectory.cutoff, SCENARIO.dt)
    assert speed > LIMIT
    assert problem == (
        f"goal: {list(goal)} m needs the virtual source to move at {speed:.3g} m/s "
        f"(a step of {needed:.3g} m from the last goal at cutoff 0.1 rad/s); "
        "this robot's limit is 0.05 m/s"
    )


@pytest.mark.slow
def test_agents_and_the_twin_refuse_the_same_goals() -> None:
    """A leader and a follower as agents, two virtual robots and the twin answer alike."""
    endpoint = free_endpoint()
    net = ["--connect", endpoint, "--fleet", "speed"]
    answering = ["r1", "r2", "r3", "r4", "twin"]
    with _router(endpoint):
        agents = [_cohesive("agent", str(PAPER), "--robot", rid, *net) for rid in ("r1", "r2")]
        twin = _cohesive("twin", str(PAPER), "--agents", "r1,r2", "--duration", "600", *net)
        try:
            for _ in range(100):  # bounded: until every robot and the twin answer
                first = _run("goal", *map(str, FAST_GOAL), *net)
                if first.stdout.count("refused") == len(answering):
                    break
            speed = _peak_by_iterating(9.99, SCENARIO.trajectory.cutoff, SCENARIO.dt)
            reason = (
                f"goal: {list(FAST_GOAL)} m needs the virtual source to move at {speed:.3g} m/s "
                "(a step of 9.99 m from the last goal at cutoff 0.1 rad/s); this robot's limit "
                "is 0.05 m/s"
            )
            assert first.stdout.splitlines() == [f"{rid}: refused: {reason}" for rid in answering]
            # From the accepted 0.5 m, 1.0 m is a 0.5 m step; from rest at 0 it was refused.
            assert _run("goal", "0", "1.0", "0", *net).returncode == 1
            assert _run("goal", "0", "0.5", "0", *net).returncode == 0
            assert _run("goal", "0", "1.0", "0", *net).returncode == 0
            assert _run("stop", *net).returncode == 0
            assert twin.wait(timeout=20) == 0
        finally:
            for process in (*agents, twin):
                if process.poll() is None:
                    process.terminate()
                process.communicate(timeout=20)


# --- soft and virtual robots obey the limit in a trial ------------------------------------

FAST_LAW = [("alpha = 0.39", "alpha = 2.0"), ("beta = 0.1092", "beta = 0.05")]
"""DSR gains under which the paper's robots outrun their source (0.061 m/s against 0.0499)."""


def _fast_scenario(tmp_path: Path) -> Path:
    text = PAPER.read_text(encoding="utf-8")
    for old, new in FAST_LAW:
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / "fast.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _dsr_reference(steps: int, limit: float | None) -> np.ndarray:
    """Eq. 13 for the paper's chain with α = 2, β = 0.05, each robot's step per update scaled
    down to ``limit``·δt [m] when it is longer; positions Y[0…steps], shape (steps+1, 4, 3)."""
    k_mat, b_vec, _ = dense_matrices(4, [(0, 1, 5.0), (1, 2, 5.0), (2, 3, 5.0)], {0: 5.0})
    alpha, beta, dt = 2.0, 0.05, SCENARIO.dt
    trajectory = SCENARIO.trajectory
    y_d = filtered_step(trajectory.step, trajectory.cutoff, dt, steps)
    out = np.zeros((steps + 1, 4, 3))
    for m in range(steps):
        past = out[m - 1] if m >= 1 else np.zeros((4, 3))
        wanted = (
            out[m]
            - alpha * beta * dt * (k_mat @ out[m])
            + alpha * beta * dt * np.outer(b_vec, y_d[m])
            + (np.eye(4) - beta * k_mat) @ (out[m] - past)
        )
        move = wanted - out[m]
        if limit is not None:
            for k in range(4):
                length = float(np.linalg.norm(move[k]))
                if length > limit * dt:
                    move[k] *= limit * dt / length
        out[m + 1] = out[m] + move
    return out


def _largest_speed(positions: np.ndarray) -> float:
    return max(
        float(np.linalg.norm(positions[m + 1, k] - positions[m, k])) / SCENARIO.dt
        for m in range(len(positions) - 1)
        for k in range(positions.shape[1])
    )


DURATION = 15.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "agents", [[], ["r1", "r2", "r3", "r4"], ["r1", "r3"]], ids=["virtual", "soft", "mixed"]
)
def test_soft_and_virtual_robots_obey_the_speed_limit(tmp_path: Path, agents: list[str]) -> None:
    steps = round(DURATION / SCENARIO.dt)
    assert _largest_speed(_dsr_reference(steps, None)) > 1.2 * LIMIT  # the law asks for more
    reference = _dsr_reference(steps, LIMIT)
    metrics, _ = launch(str(_fast_scenario(tmp_path)), agents, "lockstep", "dsr", DURATION)
    assert metrics.max_speed == pytest.approx(_largest_speed(reference), rel=1e-9)
    assert metrics.max_speed == pytest.approx(LIMIT, rel=1e-9)
    deformation = [pairwise_deformation(points) for points in reference]
    np.testing.assert_allclose(metrics.deformation, deformation, rtol=1e-9, atol=1e-15)


# --- the real-time speed measurement ------------------------------------------------------


def test_realtime_speed_is_not_the_noise_of_restated_positions() -> None:
    """Snapshots like an emulated trial's: robots at a steady 0.04 m/s, sampled 30 ± 2 ms apart,
    each position off the true one by up to 1.2 mm (the measured restating error), as the
    twin restates a hardware robot's position from its latest reading."""
    rng = np.random.default_rng(9)
    steps, speed, n = 400, 0.04, len(SCENARIO.robots)
    times = np.arange(steps + 1) * SCENARIO.dt + rng.uniform(-0.002, 0.002, steps + 1)
    direction = np.array([0.0, 1.0, 0.0])
    true = speed * times[:, None, None] * direction[None, None, :] * np.ones((1, n, 1))
    restated = true + rng.uniform(-1.2e-3, 1.2e-3, true.shape) * direction
    plan = Plan(
        scenario_path=str(PAPER),
        scenario=SCENARIO,
        agents=list(SCENARIO.robot_ids),
        clock="realtime",
        law="dsr",
        duration=steps * SCENARIO.dt,
    )
    launcher = Launcher(plan, NetworkOptions(listen=(free_endpoint(),)), lambda line: None)
    try:
        for m in range(steps + 1):
            launcher.observed.snapshots[m] = Snapshot(
                step=m,
                time=float(times[m]),
                positions=np.ascontiguousarray(restated[m], dtype="<f8").tobytes(),
                forces=bytes(24 * n),
                deformation=0.0,
                source=(0.0, 0.0, 0.0),
            )
        metrics = launcher._metrics(0, steps)
    finally:
        launcher.close()
    one_period = np.linalg.norm(np.diff(restated, axis=0), axis=2).max() / SCENARIO.dt
    assert one_period > 1.5 * LIMIT  # what differencing one period would report
    assert metrics.max_speed == pytest.approx(speed, rel=0.25)
    assert metrics.max_speed < LIMIT
