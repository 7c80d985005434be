"""The serial driver's map from the MCU's µs clock to the host clock, against the true times of
simulated reports: it counts the 2³² µs wrap (about every 71.6 minutes), and it counts a restart
of the MCU (the driver's restart fault), even one past half the wrap, and starts afresh; its
estimate is never later than the fastest delivery seen since the start or the restart (plus
the most a fitted drift carries it), and never earlier than the truth; and it follows an MCU
crystal 100 ppm off the host's through a restart, within a stated bound; a host that stalls
longer than the restart slack is no restart."""

from __future__ import annotations

import random

import pytest

from cohesive.agent.serial_driver import _SampleClock
from cohesive.protocols.clock_map import BUCKET, MAX_DRIFT

PERIOD = 0.005
"""Seconds between reports."""
FASTEST = 0.0002
"""The fastest delivery [s]: the part of the latency no clock map can see."""
WRAP = 2**32
"""The MCU counter's modulus [µs]."""
EARLY, LATE = 0.0001, 0.0001
"""With drift, a report's time is at most EARLY before and LATE after the truth plus FASTEST
[s], from three buckets after the start or a restart on."""


def _errors(clock: _SampleClock, mcu_times: list[float], host_offsets: list[float],
            latencies: list[float]) -> list[float]:  # fmt: skip
    """Estimated minus true host time of each report [s], fed in order. A report taken at MCU
    time T [s] was taken at host time T + offset and received ``latency`` later."""
    errors = []
    for mcu, offset, latency in zip(mcu_times, host_offsets, latencies, strict=True):
        taken = mcu + offset
        errors.append(clock.sample_time(round(mcu * 1e6) % WRAP, taken + latency) - taken)
    return errors


def _within_bounds(errors: list[float], seconds: float) -> bool:
    slack = MAX_DRIFT * seconds + 1e-6  # the most a fitted drift carries it, and µs rounding
    return all(FASTEST - 1e-6 <= e <= FASTEST + slack for e in errors)


def test_the_2_32_us_wrap_is_counted_not_taken_for_a_restart() -> None:
    start = WRAP * 1e-6 - 0.5  # half a second before the counter wraps
    mcu_times = [start + k * PERIOD for k in range(200)]
    latencies = [FASTEST + 0.0003 * (k % 3) for k in range(200)]
    after_wrap = next(k for k, t in enumerate(mcu_times) if t >= WRAP * 1e-6)
    latencies[after_wrap] = 0.008  # a slow delivery just after the wrap: it must not set the map
    raws = [round(t * 1e6) % WRAP for t in mcu_times]
    assert raws[after_wrap] < raws[after_wrap - 1]  # the counter did wrap
    errors = _errors(_SampleClock(), mcu_times, [1234.5] * 200, latencies)
    assert _within_bounds(errors, seconds=1.0), max(errors, key=lambda e: abs(e - FASTEST))


def test_an_mcu_restart_starts_the_map_afresh() -> None:
    before = [600.0 + k * PERIOD for k in range(100)]  # 10 minutes after power-up
    after = [0.001 + k * PERIOD for k in range(100)]  # restarted: its clock counts from zero
    host_at_restart = before[-1] + 2000.0 + PERIOD
    offsets = [2000.0] * 100 + [host_at_restart - after[0]] * 100
    latencies = [FASTEST + 0.0003 * (k % 3) for k in range(100)] * 2
    errors = _errors(_SampleClock(), before + after, offsets, latencies)
    assert _within_bounds(errors[:100], seconds=0.5)
    assert _within_bounds(errors[100:], seconds=0.5), min(errors[100:])


def test_a_restart_after_more_than_half_the_wrap_is_not_taken_for_a_wrap() -> None:
    before = [3000.0 + k * PERIOD for k in range(100)]  # 50 minutes up: past 2³¹ µs
    after = [0.001 + k * PERIOD for k in range(100)]
    host_at_restart = before[-1] + 2000.0 + PERIOD
    offsets = [2000.0] * 100 + [host_at_restart - after[0]] * 100
    latencies = [FASTEST + 0.0003 * (k % 3) for k in range(100)] * 2
    clock = _SampleClock()
    errors = _errors(clock, before + after, offsets, latencies)
    assert clock.restarts == 1
    assert _within_bounds(errors[100:], seconds=0.5), min(errors[100:])


@pytest.mark.parametrize("drift", [100e-6, -100e-6])
def test_a_crystal_100_ppm_off_is_followed_through_a_restart(drift: float) -> None:
    rng = random.Random(5)
    count = round(600.0 / PERIOD)  # ten minutes, restarted at five
    host = [7000.0 + k * PERIOD for k in range(count)]
    power_up = [host[0] - 60.0] * (count // 2) + [host[count // 2] - 0.001] * (count - count // 2)
    mcu_times = [(h - up) * (1 + drift) for h, up in zip(host, power_up, strict=True)]
    latencies = [FASTEST + 0.001 * rng.random() for _ in host]
    clock = _SampleClock()
    errors = _errors(clock, mcu_times, [h - m for h, m in zip(host, mcu_times, strict=True)],
                     latencies)  # fmt: skip
    assert clock.restarts == 1
    settle = round(3 * BUCKET / PERIOD)  # the drift is fitted once two buckets have closed
    settled = errors[settle : count // 2] + errors[count // 2 + settle :]
    worst = min(settled) - FASTEST, max(settled) - FASTEST
    assert worst[0] >= -EARLY, worst
    assert worst[1] <= LATE, worst


def test_a_host_stall_longer_than_the_restart_slack_is_no_restart() -> None:
    mcu_times = [100.0 + k * PERIOD for k in range(2000)]
    latencies = [FASTEST + 0.0003 * (k % 3) for k in range(2000)]
    stalled = range(1000, 1160)  # 0.8 s of reports, read at once when the host wakes up
    for k in stalled:
        latencies[k] = (stalled[-1] - k) * PERIOD + FASTEST
    clock = _SampleClock()
    errors = _errors(clock, mcu_times, [1234.5] * 2000, latencies)
    assert clock.restarts == 0
    assert _within_bounds(errors[:1000] + errors[stalled[-1] :], seconds=0.5)
