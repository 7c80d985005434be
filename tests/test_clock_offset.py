"""The twin's map of a robot's clock (``ClockMap`` with the twin's bound), against the true
offset and deliveries of simulated states: it is the true offset plus the fastest delivery, a
state sent "in the future" is refused and leaves it as it was (two in a row too), one that came
first is forgotten once the states after it confirm each other for ``BACK_SPAN``, and a start
whose deliveries were late costs two states."""

from __future__ import annotations

import math
from collections.abc import Iterable

from cohesive.protocols.clock_map import BACK_SPAN, ClockMap
from cohesive.twin.node import offset_bound

DT = 0.03
"""The update period [s]; robots send a state every period."""
OFFSET = 1234.5
"""The twin's clock minus the robot's [s]."""
FASTEST = 0.0002
"""The fastest delivery [s]."""


def _delivery(k: int) -> float:
    """An honest delivery time [s]: jitter of up to 2 ms, and an outlier of 70 ms now and then."""
    return FASTEST + 0.0005 * (k % 5) + (0.07 if k % 17 == 3 else 0.0)


def _feed(estimate: ClockMap, sends: Iterable[int], forged: dict[int, float]) -> list[float | None]:
    """Feed states sent at k·δt on the robot's clock; ``forged`` replaces some send times."""
    out = []
    for k in sends:
        sent = k * DT
        receipt = sent + OFFSET + _delivery(k)
        out.append(estimate.update(receipt, forged.get(k, sent)))
    return out


def test_honest_states_give_the_offset_plus_the_fastest_delivery() -> None:
    estimates = _feed(ClockMap(offset_bound(DT)), range(2000), {})
    assert None not in estimates
    for e in estimates:  # the first state came as fast as any
        assert e is not None
        assert abs(e - (OFFSET + FASTEST)) < 1e-9


def test_a_state_sent_in_the_future_is_refused_and_moves_nothing() -> None:
    bound = offset_bound(DT)
    honest = _feed(ClockMap(bound), range(200), {})
    forged = _feed(ClockMap(bound), range(200), {100: 100 * DT + 10.0})  # 10 s ahead
    assert forged[100] is None
    assert forged[:100] == honest[:100]
    assert forged[101:] == honest[101:]


def test_a_future_state_that_comes_first_is_forgotten_once_the_next_confirm_each_other() -> None:
    estimates = _feed(ClockMap(offset_bound(DT)), range(200), {0: 10.0})
    # The states after it are late by 10 s against it: a clock that went back, once they have
    # come for BACK_SPAN.
    confirmed = math.ceil(BACK_SPAN / DT) + 1
    assert all(e is not None and e < OFFSET - 9.0 for e in estimates[:confirmed])
    # Then the map starts from the confirming states: the fastest of them (every fifth state).
    for e in estimates[confirmed:]:
        assert e is not None
        assert abs(e - (OFFSET + FASTEST)) < 1e-9


def test_first_deliveries_slower_than_the_bound_refuse_two_others_then_give_way() -> None:
    bound = offset_bound(DT)
    estimate = ClockMap(bound)
    for k in range(3):  # a stall at the start: three states delivered 2 bounds late
        assert estimate.update(k * DT + OFFSET + 2 * bound, k * DT) is not None
    results = [estimate.update(k * DT + OFFSET + FASTEST, k * DT) for k in range(3, 200)]
    assert results[:2] == [None, None]  # refused and counted, as a forgery would be
    assert all(r is not None and abs(r - (OFFSET + FASTEST)) < 1e-9 for r in results[2:])


def test_future_states_in_a_row_are_refused_until_they_confirm_each_other() -> None:
    ahead = 10.0
    forged = {k: k * DT + ahead for k in (100, 101)}  # two: both refused
    estimates = _feed(ClockMap(offset_bound(DT)), range(200), forged)
    assert estimates[100:102] == [None, None]
    assert all(e is not None and abs(e - (OFFSET + FASTEST)) < 1e-9 for e in estimates[102:])


def test_a_future_state_after_a_silence_longer_than_the_window_is_refused() -> None:
    estimate = ClockMap(offset_bound(DT))
    sends = [*range(100), *range(1000, 1100)]  # 27 s of silence: the map starts afresh
    forged = {k: k * DT + 10.0 for k in (98, 99, 1001)}  # two before the silence, one after
    estimates = dict(zip(sends, _feed(estimate, sends, forged), strict=True))
    assert [estimates[k] for k in (98, 99, 1001)] == [None, None, None]
    assert estimate.jumps == 0


def test_a_stall_whose_backlog_comes_in_one_burst_is_no_jump_back() -> None:
    """The twin stalls for 0.6 s: the states sent meanwhile arrive together when it resumes,
    up to 0.6 s late. Then deliveries are on time again: nothing is refused, nothing jumps."""
    estimate = ClockMap(offset_bound(DT))
    stall = range(100, 120)
    resumed = 120 * DT + OFFSET + FASTEST
    results = []
    for k in range(300):
        sent = k * DT
        receipt = resumed if k in stall else sent + OFFSET + _delivery(k)
        results.append(estimate.update(receipt, sent))
    assert None not in results
    assert estimate.jumps == 0
    assert all(abs(e - (OFFSET + FASTEST)) < 1e-9 for e in results if e is not None)
