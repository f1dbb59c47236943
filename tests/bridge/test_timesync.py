"""TIMESYNC bookkeeping of a link (`bridge.mavlink.timesync.RoundTrips`), on chosen instants."""

from __future__ import annotations

import pytest

from bridge.mavlink.timesync import LATENCY_WINDOW_S, TIMESYNC_TIMEOUT_S, RoundTrips


def test_latency_is_half_the_largest_recent_round_trip() -> None:
    trips = RoundTrips()
    assert trips.latency_s(100.0) is None
    first = trips.request(100.0)
    second = trips.request(100.5)
    assert first != second and first > 0 and second > 0
    assert trips.answer(first, 100.2) and trips.answer(second, 100.6)
    assert trips.latency_s(100.6) == pytest.approx(0.1)  # half of 0.2 s, the larger trip


def test_an_answer_counts_once_and_a_stranger_s_not_at_all() -> None:
    trips = RoundTrips()
    stamp = trips.request(10.0)
    assert not trips.answer(stamp + 1, 10.1)
    assert trips.answer(stamp, 10.1)
    assert not trips.answer(stamp, 10.2)


def test_old_round_trips_leave_the_window_and_unanswered_requests_are_forgotten() -> None:
    trips = RoundTrips()
    stamp = trips.request(0.0)
    assert trips.answer(stamp, 0.4)
    assert trips.latency_s(0.4 + LATENCY_WINDOW_S + 0.1) is None
    late = trips.request(1.0)
    trips.request(1.0 + TIMESYNC_TIMEOUT_S + 0.1)  # forgets `late`
    assert not trips.answer(late, 7.0)


def test_a_request_at_time_zero_still_has_a_nonzero_stamp() -> None:
    assert RoundTrips().request(0.0) == 1
