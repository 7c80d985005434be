"""The per-robot laws (Eq. 2, Eq. 14), called one robot and one axis at a time with forces summed
from that robot's own springs, equal the matrix forms Eq. 4 and Eq. 13 on random networks."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cohesive.agent.laws import baseline_update, dsr_update
from tests.networks import RandomNetwork, networks
from tests.reference import dense_matrices, eq4_run, eq13_run

STEPS = 25
DT = 0.03


def _local_force(net: RandomNetwork, y: list[list[float]], k: int, axis: int) -> float:
    """Eq. 3 for robot k: Σ_j k̂_kj (y_k − y_j), over the springs that touch k only."""
    total = 0.0
    for a, b, stiff in net.springs:
        if a == k:
            total += stiff * (y[k][axis] - y[b][axis])
        elif b == k:
            total += stiff * (y[k][axis] - y[a][axis])
    return total


def _sources(data: st.DataObject) -> np.ndarray:
    values = data.draw(
        st.lists(st.floats(-1.0, 1.0), min_size=3 * STEPS, max_size=3 * STEPS), label="y_d"
    )
    return np.array(values).reshape(STEPS, 3)


def _per_robot_dsr(
    net: RandomNetwork, alpha: float, beta: float, y_d: np.ndarray, delay: int
) -> np.ndarray:
    history = [[[0.0] * 3 for _ in range(net.n)]]
    forces = [[[0.0] * 3 for _ in range(net.n)]]
    for m in range(STEPS):
        y = history[-1]
        f_now = [[_local_force(net, y, k, axis) for axis in range(3)] for k in range(net.n)]
        forces.append(f_now)
        y_next = [[0.0] * 3 for _ in range(net.n)]
        for k in range(net.n):
            for axis in range(3):
                y_past = history[m - delay][k][axis] if m - delay >= 0 else 0.0
                f_past = forces[m - delay + 1][k][axis] if m - delay >= 0 else 0.0
                y_next[k][axis] = dsr_update(
                    y[k][axis],
                    y_past,
                    f_now[k][axis],
                    f_past,
                    net.leaders.get(k, 0.0),
                    float(y_d[m, axis]),
                    alpha,
                    beta,
                    DT,
                    delay,
                )
        history.append(y_next)
    return np.array(history)


@settings(max_examples=60, deadline=None)
@given(net=networks(), data=st.data())
def test_dsr_per_robot_equals_eq13(net: RandomNetwork, data: st.DataObject) -> None:
    k_mat, b_vec, _ = dense_matrices(net.n, net.springs, net.leaders)
    lam_max = float(np.linalg.eigvalsh(k_mat)[-1])
    alpha = data.draw(st.floats(0.05, 2.0), label="alpha")
    beta = (
        data.draw(st.floats(0.05, 0.95), label="beta fraction")
        * 4.0
        / (lam_max * (alpha * DT + 2.0))
    )
    delay = data.draw(st.integers(1, 3), label="N")
    y_d = _sources(data)
    local = _per_robot_dsr(net, alpha, beta, y_d, delay)
    matrix = eq13_run(k_mat, b_vec, alpha, beta, DT, y_d, delay)
    np.testing.assert_allclose(local, matrix, rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(net=networks(), data=st.data())
def test_baseline_per_robot_equals_eq4(net: RandomNetwork, data: st.DataObject) -> None:
    k_mat, b_vec, _ = dense_matrices(net.n, net.springs, net.leaders)
    gamma = (
        data.draw(st.floats(0.05, 0.95), label="gamma fraction")
        * 2.0
        / np.linalg.eigvalsh(k_mat)[-1]
    )
    y_d = _sources(data)
    y = [[0.0] * 3 for _ in range(net.n)]
    local = [y]
    for m in range(STEPS):
        y = [
            [
                baseline_update(
                    y[k][axis],
                    _local_force(net, y, k, axis),
                    net.leaders.get(k, 0.0),
                    float(y_d[m, axis]),
                    gamma,
                )
                for axis in range(3)
            ]
            for k in range(net.n)
        ]
        local.append(y)
    np.testing.assert_allclose(
        np.array(local), eq4_run(k_mat, b_vec, gamma, y_d), rtol=0, atol=1e-12
    )


def test_laws_accept_arrays_as_the_twin_calls_them() -> None:
    """One vectorised call equals n × 3 scalar calls."""
    rng = np.random.default_rng(7)
    y, y_past, f, f_past = (rng.normal(size=(5, 3)) for _ in range(4))
    pins = np.array([[2.0], [0.0], [0.0], [1.5], [0.0]])
    y_d = rng.normal(size=3)
    vector = dsr_update(y, y_past, f, f_past, pins, y_d, 0.4, 0.1, 0.03, 2)
    scalar = np.array(
        [
            [
                dsr_update(
                    y[k, i],
                    y_past[k, i],
                    f[k, i],
                    f_past[k, i],
                    pins[k, 0],
                    y_d[i],
                    0.4,
                    0.1,
                    0.03,
                    2,
                )
                for i in range(3)
            ]
            for k in range(5)
        ]
    )
    np.testing.assert_array_equal(vector, scalar)
    np.testing.assert_array_equal(
        baseline_update(y, f, pins, y_d, 0.02),
        np.array(
            [
                [baseline_update(y[k, i], f[k, i], pins[k, 0], y_d[i], 0.02) for i in range(3)]
                for k in range(5)
            ]
        ),
    )
