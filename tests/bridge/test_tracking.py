"""Foreign tracks: dead reckoning while fresh, conservative inflation once stale, dropping."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.flight.tracking import TrackingParams, TrackReport, TrackTable


def _report(key: int, t_s: float, pos=(0.0, 0.0), vel=(1.0, 0.0)) -> TrackReport:
    return TrackReport(key=key, pos_enu_m=pos, vel_enu_m_s=vel, alt_m=10.0, t_s=t_s)


def test_fresh_track_is_dead_reckoned_without_inflation() -> None:
    table = TrackTable(TrackingParams(stale_after_s=1.0, max_speed_m_s=4.0))
    table.update(_report(7, 10.0, pos=(5.0, 5.0), vel=(1.0, -2.0)))
    (view,) = table.views(10.5)
    assert not view.stale and view.inflation_m == 0.0
    assert view.pos_enu_m == pytest.approx((5.5, 4.0))
    assert view.vel_enu_m_s == (1.0, -2.0)


def test_stale_track_keeps_last_position_and_grows_by_max_speed_times_age() -> None:
    table = TrackTable(TrackingParams(stale_after_s=1.0, max_speed_m_s=4.0, confirm_reports=1))
    table.update(_report(7, 10.0, pos=(5.0, 5.0), vel=(1.0, -2.0)))
    (view,) = table.views(13.0)
    assert view.stale and view.age_s == pytest.approx(3.0)
    assert view.pos_enu_m == (5.0, 5.0) and view.vel_enu_m_s == (0.0, 0.0)
    assert view.inflation_m == pytest.approx(12.0)


@settings(deadline=None, max_examples=50)
@given(ages=st.lists(st.floats(0.0, 50.0), min_size=2, max_size=10))
def test_inflation_never_shrinks_as_a_track_ages(ages: list[float]) -> None:
    table = TrackTable(
        TrackingParams(
            stale_after_s=1.0, drop_after_s=60.0, max_speed_m_s=3.0, max_inflation_m=100.0, confirm_reports=1
        )
    )
    table.update(_report(1, 0.0))
    inflations = [table.views(a)[0].inflation_m for a in sorted(ages)]
    assert all(b >= a for a, b in zip(inflations, inflations[1:]))
    assert max(inflations) <= 100.0


def test_older_report_does_not_replace_newer_one() -> None:
    table = TrackTable()
    table.update(_report(1, 5.0, pos=(1.0, 1.0)))
    table.update(_report(1, 4.0, pos=(9.0, 9.0)))
    assert table.views(5.0)[0].pos_enu_m == (1.0, 1.0)
    assert table.reports_seen == 2


def test_track_dropped_after_drop_after_s() -> None:
    table = TrackTable(TrackingParams(stale_after_s=1.0, drop_after_s=5.0, confirm_reports=1))
    table.update(_report(1, 0.0))
    table.update(_report(2, 4.0))
    assert [v.key for v in table.views(6.0)] == [2]
    assert table.tracks_dropped == 1 and table.keys == [2]


def test_a_one_off_report_never_coasts_but_a_confirmed_track_does() -> None:
    """A forged one-off report (5 m outside the area in the audit) grew into a 178 m disc over
    59 s; a real transmitter repeats itself (ADS-B at 2 Hz), so only a confirmed track coasts."""
    table = TrackTable(TrackingParams(stale_after_s=1.5, drop_after_s=15.0, max_speed_m_s=3.0))
    table.update(_report(1, 0.0, pos=(0.0, 0.0)))
    table.update(_report(2, 0.0, pos=(50.0, 0.0)))
    table.update(_report(2, 0.5, pos=(50.5, 0.0)))
    assert [v.key for v in table.views(1.0)] == [1, 2]  # both fresh
    (view,) = table.views(2.5)  # the one-off is gone as soon as it is stale
    assert view.key == 2 and view.stale
    assert [v.key for v in table.views(15.4)] == [2] and table.views(15.6) == []
    assert view.inflation_m <= 3.0 * 15.0


def test_params_validated() -> None:
    with pytest.raises(ValueError):
        TrackingParams(stale_after_s=5.0, drop_after_s=1.0)
