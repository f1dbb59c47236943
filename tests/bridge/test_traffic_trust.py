"""Traffic that lies, floods or does not play by our rules, fed to a real `SwarmFlight` on a
fake clock (`tests.support.fake_link`: PX4-like vehicles following the streamed velocity).

Each report is a real `codecs.TrafficReport` decoded from an ADSB_VEHICLE that pymavlink built,
handed to the flight's traffic intake as its links' readers would (`SwarmFlight._on_traffic`).
The audit cases of issue 23, each with what it did before the change:

- one report of 655 m/s set a swarm's speed margin to 462 m (every LP infeasible);
- a report with an own vehicle's address moved where the planner avoided it;
- a report 3,884 km away, or 5 km up, became an obstacle;
- 10,000 addresses stalled the planner (15 s steps);
- an aircraft flying straight through the swarm, taken for a cooperating member of a known
  swarm, touched a covering vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
from bridge.flight.trust import MAX_TRACKS, MAX_TRACKS_PLANNED
from bridge.mavlink import codecs
from bridge.mavlink.stats import Stamped
from bridge.mission import load_and_resolve
from tests.support.fake_link import FakeClock, FakeFleet, FakeStopEvent

pytestmark = pytest.mark.timeout(300)

#: S1 (ours, flown) covers the west half; S2 (another operator's, only heard) hovers east.
OWN_STARTS = {"S1-0": (20.0, 30.0), "S1-1": (20.0, 70.0)}
S2_SPOTS = {"S2-0": (80.0, 30.0), "S2-1": (80.0, 70.0)}
RADIUS_M = 1.0
MAX_SPEED_M_S = 3.0
#: The first fake seconds: every own vehicle is in OFFBOARD after 1.3 s (PX4's setpoints first).
ACTIVE_AT_S = 1.3


def _mission(tmp_path: Path, s2_starts: list[tuple[float, float]] | None = None) -> Any:
    s2 = "\n".join(f"      - {{start_enu_m: [{x}, {y}]}}" for x, y in (s2_starts or [(80, 30), (80, 70)]))
    text = f"""\
name: traffic-trust
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area: {{enu_m: [[0, 0], [100, 0], [100, 100], [0, 100]]}}
control: {{rate_hz: 10}}
swarms:
  - name: S1
    radius_m: {RADIUS_M}
    max_speed_m_s: {MAX_SPEED_M_S}
    altitude_m: 4.0
    vehicles:
      - {{start_enu_m: [20, 30]}}
      - {{start_enu_m: [20, 70]}}
  - name: S2
    radius_m: {RADIUS_M}
    max_speed_m_s: {MAX_SPEED_M_S}
    altitude_m: 4.0
    vehicles:
{s2}
"""
    path = tmp_path / "mission.yaml"
    path.write_text(text, encoding="utf-8")
    return swarm_mission_from_plan(load_and_resolve(path), "S1")


_MAV = mavlink2.MAVLink(None, 1, 1)


def traffic_report(
    mission: Any, icao: int, pos_enu_m: tuple[float, float], vel_enu_m_s: tuple[float, float], *, alt_m: float = 4.0
) -> codecs.TrafficReport:
    """An ADSB_VEHICLE as a receiver relays it, built by pymavlink and decoded by our codec."""
    lat, lon, _ = (float(x) for x in mission.frame.enu_to_geodetic([pos_enu_m[0], pos_enu_m[1], alt_m]))
    speed = math.hypot(*vel_enu_m_s)
    heading = math.degrees(math.atan2(vel_enu_m_s[0], vel_enu_m_s[1])) % 360.0
    msg = _MAV.adsb_vehicle_encode(
        icao,
        round(lat * 1e7),
        round(lon * 1e7),
        1,  # ADSB_ALTITUDE_TYPE_GEOMETRIC
        round((alt_m + 45.0) * 1000),
        round(heading * 100) % 36000,
        min(65535, round(speed * 100)),
        0,
        b"TRAFFIC",
        14,  # ADSB_EMITTER_TYPE_UAV
        0,
        0x1FF,  # every field valid
        0,
    )
    (decoded,) = mavlink2.MAVLink(None).parse_buffer(bytearray(msg.pack(_MAV)))
    return codecs.decode_traffic_report(decoded)


def icao_of(mission: Any, name: str) -> int:
    (target,) = [v for v in mission.vehicles if v.name == name]
    return int(target.icao_address)


@dataclass
class Flown:
    flight: SwarmFlight
    fleet: FakeFleet
    clock: FakeClock
    own_track_m: dict[str, list[tuple[float, np.ndarray]]] = field(default_factory=dict)
    """Each own fake vehicle's position every 0.1 s of fake time (s from the start, ENU m)."""
    error: BaseException | None = None


def fly(
    tmp_path: Path, *, duration_s: float, traffic: Any, s2_starts: list[tuple[float, float]] | None = None
) -> Flown:
    """Fly S1 on the fake clock; `traffic(flight, mission, t_s)` returns the reports to feed
    at fake time `t_s` (s from the start), called every 0.1 s from the vehicles' activation."""
    mission = _mission(tmp_path, s2_starts)
    clock = FakeClock()
    stop = FakeStopEvent(clock)
    fleet = FakeFleet.for_mission(mission, clock, starts_enu_m=OWN_STARTS)
    flight = SwarmFlight(
        mission, settings=FlightSettings(), duration_s=duration_s, stop_event=stop, clock=clock, link_factory=fleet
    )
    flown = Flown(flight=flight, fleet=fleet, clock=clock)

    def tick() -> None:
        t_s = clock() - clock.start_s
        for name, link in fleet.links.items():
            if link.vehicle is not None:
                flown.own_track_m.setdefault(name, []).append((t_s, np.array(link.vehicle.pos_enu_m[:2])))
        if t_s < ACTIVE_AT_S or not fleet.links:
            return
        relay = next(iter(fleet.links.values()))
        for report in traffic(flight, mission, t_s, flown):
            flight._on_traffic(relay, Stamped(report, clock()))  # type: ignore[arg-type]

    clock.every(0.1, tick)
    clock.at(clock.start_s + duration_s + 60.0, stop.set)
    try:
        flight.run()
    except Exception as exc:  # noqa: BLE001 - the test judges it
        flown.error = exc
    return flown


def hovering_s2(mission: Any, t_s: float) -> list[codecs.TrafficReport]:
    """S2's vehicles hovering on their spots, reported at 2 Hz."""
    if round(t_s * 10) % 5:
        return []
    return [traffic_report(mission, icao_of(mission, n), p, (0.0, 0.0)) for n, p in S2_SPOTS.items()]


def min_clearance_to(flown: Flown, intruder_at: Any) -> float:
    """Smallest disc clearance between any own vehicle and the intruder's true position."""
    worst = math.inf
    for samples in flown.own_track_m.values():
        for t_s, pos in samples:
            where = intruder_at(t_s)
            if where is not None:
                worst = min(worst, float(np.hypot(*(pos - np.asarray(where)))) - 2 * RADIUS_M)
    return worst


def test_one_report_cannot_set_a_swarms_margin(tmp_path: Path) -> None:
    """Before: one ADSB_VEHICLE of 655 m/s with S2-0's address made S2's speed margin 462 m."""

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = hovering_s2(mission, t_s)
        if abs(t_s - 5.0) < 0.05:
            out.append(traffic_report(mission, icao_of(mission, "S2-0"), S2_SPOTS["S2-0"], (655.35, 0.0)))
        return out

    flown = fly(tmp_path, duration_s=12.0, traffic=traffic)
    report = flown.flight.report
    assert flown.error is None, flown.error
    assert report.traffic_rejected.get("speed") == 1, report.traffic_rejected
    # The speed margin stays what S2's own top speed allows (response time x 3 m/s).
    assert report.tracking_margin_max_m is not None and report.tracking_margin_max_m <= 3.0 * MAX_SPEED_M_S
    assert report.infeasible_steps == 0


def test_own_address_is_never_taken_from_traffic_and_a_false_claim_is_counted(tmp_path: Path) -> None:
    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = hovering_s2(mission, t_s)
        if round(t_s * 10) % 5 == 0:
            # S1-0's own address, 30 m east of where S1-0 is.
            out.append(traffic_report(mission, icao_of(mission, "S1-0"), (50.0, 30.0), (0.0, 0.0)))
        return out

    flown = fly(tmp_path, duration_s=8.0, traffic=traffic)
    report = flown.flight.report
    assert flown.error is None, flown.error
    assert report.traffic_rejected.get("own_address_spoofed", 0) >= 10, report.traffic_rejected
    assert any("spoofed" in e["text"] and "S1-0" in e["text"] for e in report.events)
    assert flown.flight.tracks.keys == sorted(icao_of(flown.flight.mission, n) for n in S2_SPOTS)


def test_reports_beyond_range_or_altitude_band_are_ignored(tmp_path: Path) -> None:
    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = hovering_s2(mission, t_s)
        if round(t_s * 10) % 5 == 0:
            far = traffic_report(mission, 0xABC001, (50.0, 50.0), (0.0, 0.0))
            out.append(codecs.TrafficReport(**{**far.__dict__, "lat_deg": 89.9}))
            out.append(traffic_report(mission, 0xABC002, (50.0, 50.0), (0.0, 0.0), alt_m=5000.0))
        return out

    flown = fly(tmp_path, duration_s=6.0, traffic=traffic)
    rejected = flown.flight.report.traffic_rejected
    assert flown.error is None, flown.error
    assert rejected.get("range", 0) >= 5 and rejected.get("altitude", 0) >= 5, rejected
    assert 0xABC001 not in flown.flight.tracks.keys and 0xABC002 not in flown.flight.tracks.keys


def test_a_flood_of_addresses_is_bounded(tmp_path: Path) -> None:
    """10,000 addresses at once, plausible and inside the area: the table keeps MAX_TRACKS, a
    step plans around MAX_TRACKS_PLANNED of them, and the swarm keeps flying."""
    rng = np.random.default_rng(5)
    flood_pos = rng.uniform(40.0, 60.0, (10_000, 2))

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = hovering_s2(mission, t_s)
        if abs(t_s - 4.0) < 0.05:
            out += [traffic_report(mission, 0x100000 + k, tuple(p), (0.0, 0.0)) for k, p in enumerate(flood_pos)]
        return out

    flown = fly(tmp_path, duration_s=8.0, traffic=traffic)
    report = flown.flight.report
    assert flown.error is None, flown.error
    assert report.outcome == "duration reached", report.outcome
    assert len(flown.flight.tracks.keys) <= MAX_TRACKS + len(S2_SPOTS)  # the unknown ones and S2
    rejected = report.traffic_rejected
    refused = sum(rejected.get(why, 0) for why in ("new_track_rate", "table_full", "evicted"))
    assert refused >= 10_000 - MAX_TRACKS, rejected
    assert report.traffic_not_planned > 0
    assert report.tracks_seen <= MAX_TRACKS + report.traffic_rejected.get("evicted", 0) + 2
    assert MAX_TRACKS_PLANNED < MAX_TRACKS


def test_every_mission_aircraft_is_tracked_beyond_the_unknown_aircraft_cap(tmp_path: Path) -> None:
    """A foreign swarm larger than MAX_TRACKS (80 vehicles) and a flood of unknown addresses:
    each of the 80 keeps its track (a 4 x 25 flight lost 11 of its 75 foreign vehicles to the cap
    and touched one), and the unknown ones stay within their share."""
    starts = [(60.0 + 5.0 * (k % 8), 8.0 + 9.0 * (k // 8)) for k in range(80)]
    assert len(starts) > MAX_TRACKS
    rng = np.random.default_rng(9)
    flood_pos = rng.uniform(40.0, 60.0, (500, 2))

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out: list[codecs.TrafficReport] = []
        if round(t_s * 10) % 5 == 0 and t_s >= 2.0:  # at 2 Hz, the flood from 2 s, S2 from 3 s
            out += [traffic_report(mission, 0x200000 + k, tuple(p), (0.0, 0.0)) for k, p in enumerate(flood_pos)]
            if t_s >= 3.0:
                out += [
                    traffic_report(mission, icao_of(mission, f"S2-{k}"), p, (0.0, 0.0)) for k, p in enumerate(starts)
                ]
        return out

    flown = fly(tmp_path, duration_s=8.0, traffic=traffic, s2_starts=starts)
    assert flown.error is None, flown.error
    keys = set(flown.flight.tracks.keys)
    missing = [k for k in range(80) if icao_of(flown.flight.mission, f"S2-{k}") not in keys]
    assert missing == [], f"S2 vehicles without a track: {missing}"
    unknown = [k for k in keys if k >= 0x200000 and k < 0x200000 + 500]
    assert 0 < len(unknown) <= MAX_TRACKS


@pytest.mark.parametrize("identity", ["unknown", "S2-0"])
def test_an_aircraft_flying_straight_through_is_avoided(tmp_path: Path, identity: str) -> None:
    """A transit at our own top speed straight at S1-0 and on, reacting to nobody. With S2-0's
    address it is first taken for a cooperating S2 vehicle, until its motion departs from S2's
    law (classified within seconds, long before it arrives)."""
    start, speed = np.array([99.0, 30.0]), MAX_SPEED_M_S
    depart_s = 3.0

    def at(t_s: float) -> np.ndarray | None:
        if t_s < depart_s:
            return start
        pos = start + np.array([-speed, 0.0]) * (t_s - depart_s)
        return pos if pos[0] > 1.0 else None

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = [
            r for r in hovering_s2(mission, t_s) if identity == "unknown" or r.icao_address != icao_of(mission, "S2-0")
        ]
        pos = at(t_s)
        if pos is not None and round(t_s * 10) % 5 == 0:
            icao = 0xABC123 if identity == "unknown" else icao_of(mission, "S2-0")
            vel = (0.0, 0.0) if t_s < depart_s else (-speed, 0.0)
            out.append(traffic_report(mission, icao, (float(pos[0]), float(pos[1])), vel))
        return out

    flown = fly(tmp_path, duration_s=40.0, traffic=traffic)
    assert flown.error is None, flown.error
    clearance = min_clearance_to(flown, at)
    assert clearance >= 0.0, f"the discs met: {clearance:.3f} m"
    if identity == "S2-0":
        assert flown.flight.report.noncooperative_tracks.get("S2-0", 0) >= 1
        assert any("S2-0 does not follow" in e["text"] for e in flown.flight.report.events)


def test_a_herding_track_cannot_push_a_vehicle_out_of_the_area_or_into_another(tmp_path: Path) -> None:
    """A fake aircraft shadowing S1-0 2.2 m to its east (0.2 m from contact) and pressing west
    for 60 s. It cannot be told from a real one, so it is avoided and S1-0 gives way; the area
    edge and S1-1 stay hard limits. (Before: the same track pushed S1-0 23.5 m, to the edge.)"""

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        out = hovering_s2(mission, t_s)
        if t_s > 3.0 and round(t_s * 10) % 5 == 0:
            pos = flown.fleet.links["S1-0"].vehicle.pos_enu_m  # type: ignore[union-attr]
            out.append(traffic_report(mission, 0xBAD001, (float(pos[0]) + 2.2, float(pos[1])), (-1.0, 0.0)))
        return out

    flown = fly(tmp_path, duration_s=63.0, traffic=traffic)
    assert flown.error is None, flown.error
    s10 = np.array([p for _, p in flown.own_track_m["S1-0"]])
    s11 = np.array([p for _, p in flown.own_track_m["S1-1"]])
    n = min(len(s10), len(s11))
    assert s10[:, 0].min() >= -flown.flight.settings.area_tol_m, s10[:, 0].min()
    assert np.all(s10[:, 1] >= -flown.flight.settings.area_tol_m) and np.all(s10[:, 1] <= 100.5)
    gap = np.hypot(*(s10[:n] - s11[:n]).T) - 2 * RADIUS_M
    assert gap.min() >= 0.0, gap.min()


def test_a_vehicle_blown_out_of_the_area_goes_back_around_an_aircraft_not_through_it(tmp_path: Path) -> None:
    """A gust puts S1-0 8 m west of the area, with an aircraft hovering 7 m away on the straight
    line back to the area's centroid. Before: a vehicle outside the area was flown straight at
    the centroid in place of the step's velocity (no LP, no safety pass), into the aircraft. Now
    the step flies it back (its LP's area edges) and keeps the aircraft avoided."""
    blown_at_s, blown_to = 4.0, np.array([-8.0, 30.0])
    centroid = np.array([50.0, 50.0])
    heading = (centroid - blown_to) / np.linalg.norm(centroid - blown_to)
    aircraft = blown_to + 7.0 * heading

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        if abs(t_s - blown_at_s) < 0.05:
            vehicle = flown.fleet.links["S1-0"].vehicle
            assert vehicle is not None
            down_m = float(vehicle.pos_ned_m[2])
            vehicle.pos_ned_m = vehicle.frame.mission_enu_to_local_ned([blown_to[0], blown_to[1], 0.0])
            vehicle.pos_ned_m[2] = down_m
            vehicle.vel_ned_m_s = np.zeros(3)
        out = hovering_s2(mission, t_s)
        if t_s >= blown_at_s - 1.0 and round(t_s * 10) % 5 == 0:
            out.append(traffic_report(mission, 0xABC777, (float(aircraft[0]), float(aircraft[1])), (0.0, 0.0)))
        return out

    flown = fly(tmp_path, duration_s=25.0, traffic=traffic)
    assert flown.error is None, flown.error
    clearance = min_clearance_to(flown, lambda t_s: aircraft if t_s >= blown_at_s else None)
    assert clearance >= 0.0, f"S1-0 met the aircraft: {clearance:.3f} m"
    track = np.array([p for t_s, p in flown.own_track_m["S1-0"] if t_s > blown_at_s + 0.1])
    assert track[0, 0] < -7.0, track[0]  # it was blown out
    assert track[-1, 0] >= 0.0, f"S1-0 still outside the area at the end: {track[-1]}"
    assert any("S1-0 outside the area" in e["text"] for e in flown.flight.report.events)


def test_a_silent_own_vehicle_is_avoided_within_what_it_can_fly_before_its_failsafe(tmp_path: Path) -> None:
    """S1-1 stops talking at 5 s (still hears; its setpoints stop, PX4's offboard-loss failsafe
    holds it). Its obstacle is grown by what it may fly before it stops: until stale (1 s), its
    autopilot's setpoint-loss timeout (1 s) and a few response times, at 3 m/s. Before: by max
    speed x its age, without end (110 m after 35 s, the whole area fled; the silent-vehicle
    fault case ended in a squeeze and a contact)."""

    def traffic(flight: Any, mission: Any, t_s: float, flown: Flown) -> list[codecs.TrafficReport]:
        if abs(t_s - 5.0) < 0.05:
            vehicle = flown.fleet.links["S1-1"].vehicle
            assert vehicle is not None
            vehicle.silence(flown.clock(), math.inf)
        return hovering_s2(mission, t_s)

    flown = fly_recording(tmp_path, duration_s=40.0, traffic=traffic)
    assert flown.error is None, flown.error
    margins = [p.safety_margin_m for others in flown.others for p in others.params if p.name == "own-S1-1"]
    assert len(margins) > 100, len(margins)  # avoided from ~6 s to the end
    assert max(margins) <= 15.0, max(margins)
    s10 = np.array([p for _, p in flown.own_track_m["S1-0"]])
    assert s10.min() >= -0.5 and s10.max() <= 100.5, (s10.min(), s10.max())


@dataclass
class FlownRecording(Flown):
    others: list[Any] = field(default_factory=list)
    """Every step's `PlannerOthers`."""


def fly_recording(tmp_path: Path, *, duration_s: float, traffic: Any) -> FlownRecording:
    """`fly`, keeping every step's planner inputs besides the own swarm."""
    kept: list[Any] = []
    original = SwarmFlight._obstacles

    def recording(self: SwarmFlight, now_s: float, active: Any) -> Any:
        out = original(self, now_s, active)
        kept.append(out)
        return out

    SwarmFlight._obstacles = recording  # type: ignore[method-assign]
    try:
        flown = fly(tmp_path, duration_s=duration_s, traffic=traffic)
    finally:
        SwarmFlight._obstacles = original  # type: ignore[method-assign]
    return FlownRecording(**flown.__dict__, others=kept)
