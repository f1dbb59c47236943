"""The traffic receiver: ADSB_VEHICLE reports of the other vehicles within range, noise and loss."""

from __future__ import annotations

import statistics

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.adsb import ICAO_BASE, callsign, icao_address
from sitl.manifest import AdsbConfig


def _reports(client, seconds: float) -> list:
    return [m for _, m in client.pump(seconds) if m.get_type() == "ADSB_VEHICLE"]


def test_each_vehicle_reports_the_others_within_range_only(sim_factory) -> None:
    sim, clients = sim_factory(3, spacing_m=10.0, adsb=AdsbConfig(range_m=15.0, rate_hz=5.0))
    reports = _reports(clients[0], 1.0)
    seen = {m.ICAO_address for m in reports}
    assert seen == {icao_address(2)}  # vehicle 2 at 10 m; vehicle 3 at 20 m is out of range
    middle = {m.ICAO_address for m in _reports(clients[1], 1.0)}
    assert middle == {icao_address(1), icao_address(3)}  # never itself
    r = reports[-1]
    t2 = sim.truth(2)
    assert r.lat == round(t2.lat_deg * 1e7) and r.lon == round(t2.lon_deg * 1e7)
    assert r.altitude == round(t2.alt_amsl_m * 1000)
    assert r.altitude_type == mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC
    assert r.callsign == "V2"
    for flag in (
        mavlink2.ADSB_FLAGS_VALID_COORDS,
        mavlink2.ADSB_FLAGS_VALID_ALTITUDE,
        mavlink2.ADSB_FLAGS_VALID_VELOCITY,
        mavlink2.ADSB_FLAGS_SIMULATED,
    ):
        assert r.flags & flag
    # About rate_hz reports per neighbour per second.
    assert 4 <= len(reports) <= 6


def test_adsb_noise_and_loss_are_measured(sim_factory) -> None:
    from tests.sitl.conftest import HOME

    sigma, loss, rate = 2.0, 0.4, 25.0
    sim, clients = sim_factory(
        2,
        spacing_m=10.0,
        adsb=AdsbConfig(range_m=100.0, rate_hz=rate, pos_noise_m=sigma, loss=loss),
        telemetry_rate_hz=25.0,
        physics_rate_hz=50.0,
    )
    seconds = 2.0
    reports = _reports(clients[0], seconds)
    expected = rate * seconds
    assert len(reports) / expected == pytest.approx(1.0 - loss, abs=0.15)
    alts = [m.altitude / 1000.0 for m in reports]
    assert statistics.pstdev(alts) == pytest.approx(sigma, rel=0.3)
    assert statistics.fmean(alts) == pytest.approx(HOME.alt_amsl_m, abs=4 * sigma / len(alts) ** 0.5)


def test_adsb_off_when_range_is_zero(sim_factory) -> None:
    sim, clients = sim_factory(2, adsb=AdsbConfig(range_m=0.0))
    assert _reports(clients[0], 0.7) == []


def test_icao_and_callsign_are_stable() -> None:
    assert icao_address(7) == ICAO_BASE + 7
    assert callsign("alpha-1", 3) == b"ALPHA1"
    assert callsign("***", 12) == b"SC012"
    assert len(callsign("a-very-long-name", 1)) == 8


def test_every_receiver_relays_the_same_broadcast(sim_factory) -> None:
    """The schedule and the noise are the transmitter's: two receivers in range hear the same
    reports of a third vehicle (same position noise, same instants), so a planner that gets both
    copies can tell they are one report (`bridge.flight.trust.RelayDedup`)."""
    sim, clients = sim_factory(
        3, spacing_m=5.0, adsb=AdsbConfig(range_m=50.0, rate_hz=5.0, pos_noise_m=1.0), physics_rate_hz=50.0
    )
    first = _reports(clients[0], 1.5)
    second = _reports(clients[1], 0.3)  # its socket kept what was sent meanwhile

    def heard(reports: list) -> set[tuple[int, int, int]]:
        return {(m.lat, m.lon, m.altitude) for m in reports if m.ICAO_address == icao_address(3)}

    a, b = heard(first), heard(second)
    assert len(a) >= 5
    # Noisy positions at 1 m: only the same broadcast gives the same three integers.
    assert len(a & b) >= len(a) - 1
