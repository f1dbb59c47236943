"""One report relayed by many own vehicles is one track update (`trust.RelayDedup`).

Every autopilot relays every ADSB_VEHICLE its receiver hears, so a swarm of 25 hands its planner
25 copies of each broadcast, a few ms apart on different links. The copies are dropped before
the gate, the transform and the filter, and counted (`FlightReport.traffic_duplicates`); what
identifies a copy is the address and the whole content, so no other report, a forged one
included, can suppress a genuine one. The flight is built but not flown: its traffic intake is
called as the links' readers call it.
"""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

from bridge.flight.controller import FlightSettings, SwarmFlight
from bridge.flight.trust import MAX_RELAY_REPORTS, RELAY_DUPLICATE_WINDOW_S, RelayDedup
from bridge.mavlink.stats import Stamped
from tests.bridge.test_traffic_trust import S2_SPOTS, _mission, icao_of, traffic_report

T0_S = 1000.0


def _flight(tmp_path: Path) -> SwarmFlight:
    mission = _mission(tmp_path)
    return SwarmFlight(
        mission,
        settings=FlightSettings(),
        duration_s=1.0,
        stop_event=threading.Event(),
        clock=lambda: T0_S,
        link_factory=None,  # type: ignore[arg-type]  # never opened
    )


def _relay(flight: SwarmFlight, report: object, received_s: float, via: str) -> None:
    flight._on_traffic(SimpleNamespace(name=via), Stamped(report, received_s))  # type: ignore[arg-type]


def test_a_copy_within_the_window_is_dropped_and_a_later_one_is_new() -> None:
    dedup = RelayDedup()
    assert not dedup.is_copy("report", 10.0)
    assert dedup.is_copy("report", 10.004)
    assert dedup.is_copy("report", 10.0 + RELAY_DUPLICATE_WINDOW_S - 0.01)
    # The same content one broadcast later (a hovering aircraft) is a new report.
    assert not dedup.is_copy("report", 10.5)
    assert dedup.is_copy("report", 10.51)
    assert not dedup.is_copy("other", 10.51)
    assert dedup.duplicates == 3


def test_the_dedup_table_is_bounded_and_forgets_the_oldest_first() -> None:
    dedup = RelayDedup()
    for k in range(10 * MAX_RELAY_REPORTS):
        assert not dedup.is_copy(k, 1.0)
    assert len(dedup._first_s) == MAX_RELAY_REPORTS
    assert dedup.is_copy(10 * MAX_RELAY_REPORTS - 1, 1.0)  # the newest is remembered
    assert not dedup.is_copy(0, 1.0)  # the oldest was forgotten: taken again, never lost


def test_25_relays_of_one_report_are_one_track_update(tmp_path: Path) -> None:
    flight = _flight(tmp_path)
    mission = flight.mission
    icao = icao_of(mission, "S2-0")
    for k in range(3):  # three broadcasts, 0.5 s apart, each relayed by 25 own links
        report = traffic_report(mission, icao, (S2_SPOTS["S2-0"][0] + 0.5 * k, S2_SPOTS["S2-0"][1]), (1.0, 0.0))
        for i in range(25):
            _relay(flight, report, T0_S + 0.5 * k + 0.002 * i, f"S1-{i}")
    assert flight.tracks.reports_seen == 3
    assert flight.report.traffic_duplicates == 3 * 24
    assert sum(flight.report.traffic_reports.values()) == 75
    assert flight.report.traffic_reports["S1-7"] == 3
    latest = flight.tracks.latest(icao)
    assert latest is not None and latest.t_s == T0_S + 1.0 and latest.source == "S1-0"


def test_a_hovering_aircraft_is_updated_at_every_broadcast(tmp_path: Path) -> None:
    flight = _flight(tmp_path)
    report = traffic_report(flight.mission, icao_of(flight.mission, "S2-1"), S2_SPOTS["S2-1"], (0.0, 0.0))
    for k in range(4):  # the same content every 0.5 s: new reports, each relayed twice
        _relay(flight, report, T0_S + 0.5 * k, "S1-0")
        _relay(flight, report, T0_S + 0.5 * k + 0.003, "S1-1")
    assert flight.tracks.reports_seen == 4
    assert flight.report.traffic_duplicates == 4


def test_a_forged_report_cannot_suppress_the_genuine_one(tmp_path: Path) -> None:
    """A forgery with the aircraft's address but another position, or with another address,
    arriving first: the genuine report that follows within the window is still taken."""
    flight = _flight(tmp_path)
    mission = flight.mission
    icao = icao_of(mission, "S2-0")
    spot = S2_SPOTS["S2-0"]
    forged = traffic_report(mission, icao, (spot[0] + 0.3, spot[1]), (0.0, 0.0))
    decoy = traffic_report(mission, icao + 1000, spot, (0.0, 0.0))
    genuine = traffic_report(mission, icao, spot, (0.0, 0.0))
    _relay(flight, forged, T0_S, "S1-0")
    _relay(flight, decoy, T0_S + 0.001, "S1-0")
    _relay(flight, genuine, T0_S + 0.002, "S1-1")
    _relay(flight, genuine, T0_S + 0.004, "S1-0")  # the genuine one's own copy: dropped
    assert flight.report.traffic_duplicates == 1
    latest = flight.tracks.latest(icao)
    assert latest is not None and latest.t_s == T0_S + 0.002 and latest.source == "S1-1"


def test_a_one_off_report_relayed_by_every_vehicle_stays_unconfirmed(tmp_path: Path) -> None:
    """A track is confirmed by 2 reports (a real transmitter repeats itself, a one-off forgery
    does not); the 25 copies of one broadcast are one report, so a one-off is forgotten as soon
    as it is stale instead of coasting (before the dedup its copies confirmed it at once)."""
    flight = _flight(tmp_path)
    icao = 0xABC123  # no vehicle of the mission
    report = traffic_report(flight.mission, icao, (50.0, 50.0), (0.0, 0.0))
    for i in range(25):
        _relay(flight, report, T0_S + 0.002 * i, f"S1-{i}")
    assert [v.key for v in flight.tracks.views(T0_S + 1.0)] == [icao]
    stale_s = flight.tracks.params.stale_after_s
    assert flight.tracks.views(T0_S + stale_s + 0.1) == []
    assert flight.tracks.latest(icao) is None
