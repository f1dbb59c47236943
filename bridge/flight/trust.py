"""What a swarm process believes of the traffic it hears: plausibility before trust, and
reciprocity as a hypothesis tested on every foreign vehicle.

ADS-B is an unauthenticated broadcast and a radio link carries whatever is transmitted, so a
traffic report is a claim. Two pure parts here, on the caller's clock:

- `TrafficGate` judges one report before it may touch a track: a position that exists (finite,
  on the globe), a speed a small aircraft can fly (`TRAFFIC_MAX_SPEED_M_S`: one report of 655
  m/s set a swarm's speed margin to 462 m and made every LP infeasible), within range of the
  area (`TRAFFIC_RANGE_M`: a report 3,884 km away was an obstacle), within an altitude band of
  the mission (`TRAFFIC_ALT_BAND_M`), and not claiming to be one of our own vehicles (our own
  telemetry is authoritative; a conflicting claim is counted as spoofing). Every refusal is
  counted by its reason; the track table's own innovation gate judges continuity after it.
- `RelayDedup`, held by the gate, drops the copies of one report that several own vehicles
  relay (every autopilot relays every ADSB_VEHICLE its receiver hears, so a swarm of 25 hands
  its planner 25 copies of each broadcast) before any of them costs a transform, the gate or a
  filter update.
- `ReciprocityTest` classifies each foreign vehicle of a known swarm as cooperative (its
  observed velocity follows what its swarm's Algorithm 1 would command, the paper's
  assumption 2: it keeps the shared responsibility) or not (avoided in full,
  `planner.params.NonCooperative`), with hysteresis; an address that belongs to no swarm of the
  mission is non-cooperative from its first report. The test is a deterministic function of
  the observations, so planners that observe alike classify alike.

What is guaranteed, and what is not: a cooperative vehicle keeps the paper's guarantee. A
non-cooperative one is assumed to keep its observed velocity over the ORCA horizon; against one
no faster than our vehicles, flying straight (a transit, a head-on pass, a crossing) or
hovering, a vehicle with room to move keeps clear (`tests/planner/test_noncooperative.py`, and
the intruder campaign in benchmarks/). One that manoeuvres at us, faster than we can fly, or
that is heard late (beyond the response time the margins assume) can still reach us: no
planner can promise otherwise. A plausible fake cannot be told from a real aircraft and is
avoided like one, but the area edges, the zones and the own vehicles stay hard constraints, so
no track can push a vehicle out of the area, into a zone or into another vehicle.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np

from bridge.mavlink.stats import TokenBucket

#: The fastest traffic report believed, m/s: above any small multirotor or fixed-wing UAV that
#: shares low airspace with a swarm (racing quadcopters reach ~40 m/s). A faster report is
#: refused ("speed"); a real aircraft that fast is beyond what a 2-D swarm planner can avoid.
TRAFFIC_MAX_SPEED_M_S = 45.0
#: Reports farther than this from the area (its bounding circle) are ignored ("range"), m: at
#: TRAFFIC_MAX_SPEED_M_S an aircraft there is more than 40 s from the area.
TRAFFIC_RANGE_M = 2000.0
#: Reports more than this above or below the mission's flight altitude are ignored ("altitude"), m.
TRAFFIC_ALT_BAND_M = 300.0
#: Tracks of aircraft no mission vehicle is (unknown addresses) held at once, beside the
#: mission's own aircraft (always held: the mission bounds them); a new unknown address beyond
#: this replaces the farthest unknown track if it is nearer, and is refused ("table_full")
#: otherwise, so a flood of addresses costs bounded memory and time and cannot hide a near
#: aircraft behind far ones.
MAX_TRACKS = 64
#: Non-cooperative tracks given to the planner per step, the most urgent first (time to
#: possible contact): a flood costs a bounded step.
MAX_TRACKS_PLANNED = 12
#: New addresses admitted per second (a token bucket of NEW_TRACK_BURST): more aircraft than
#: this do not appear over one field in a second; a flood of fresh addresses beyond it is
#: refused ("new_track_rate") before it costs a transform, a filter and a table slot each.
NEW_TRACKS_PER_S = 20.0
NEW_TRACK_BURST = 64
#: A claim to be one of our own vehicles farther than this from where its own telemetry puts
#: it (plus its max speed times the telemetry's age) is counted as spoofing, m.
OWN_CLAIM_TOLERANCE_M = 10.0


#: Two reports with the same address and fields received this close together are one broadcast
#: relayed by several own vehicles (their copies arrive within a few ms of each other, on
#: different links), s. A real new report of the aircraft comes one broadcast period later
#: (0.5 s at ADS-B Out's 2 Hz, 0.1 s at the 10 Hz some simulated receivers used) and differs in
#: position unless the aircraft hovers; a hovering one's unchanged report is a new one after this.
RELAY_DUPLICATE_WINDOW_S = 0.3
#: Distinct reports remembered for that check (oldest forgotten first): every aircraft's last few
#: reports at MAX_TRACKS aircraft; a flood of addresses only makes its own copies cost a full
#: intake again, never memory or a genuine report.
MAX_RELAY_REPORTS = 4 * MAX_TRACKS

_EARTH_RADIUS_M = 6_371_000.0


@dataclass
class RelayDedup:
    """The reports already taken in the last `RELAY_DUPLICATE_WINDOW_S` (pure, O(1) a report,
    at most `MAX_RELAY_REPORTS` remembered).

    A report is identified by its whole content: the address AND every field (position,
    altitude, velocity, heading, time since last contact, flags, callsign), so a report of
    another content, a forged one included, can never make a genuine one look like a copy. A
    frame reaches it only once its link has accepted it (signature, system id, address): a
    forged frame is refused before it could be remembered. One that carried exactly the same
    content as a genuine report would add nothing the genuine one does not.
    """

    window_s: float = RELAY_DUPLICATE_WINDOW_S
    capacity: int = MAX_RELAY_REPORTS
    duplicates: int = 0
    """Copies dropped."""
    _first_s: OrderedDict[Hashable, float] = field(default_factory=OrderedDict)
    """Each remembered report's first receipt, monotonic s, oldest first."""

    def is_copy(self, report: Hashable, received_s: float) -> bool:
        """True (and counted) when `report` was already taken less than `window_s` ago;
        otherwise it is remembered as taken at `received_s`."""
        first_s = self._first_s.get(report)
        if first_s is not None and 0.0 <= received_s - first_s < self.window_s:
            self.duplicates += 1
            return True
        if first_s is not None:
            del self._first_s[report]  # the same content heard again later: a new report
        self._first_s[report] = received_s
        if len(self._first_s) > self.capacity:
            self._first_s.popitem(last=False)
        return False


@dataclass
class TrafficGate:
    """Plausibility of single traffic reports (pure; counters by reason)."""

    centre_enu_m: tuple[float, float]
    """The area's centre in mission ENU, m."""
    radius_m: float
    """The area's bounding-circle radius about `centre_enu_m`, m."""
    flight_alt_m: float
    """The mission's flight altitude above the origin, m."""
    origin_lat_lon_deg: tuple[float, float]
    """The mission frame's origin, for the cheap range check before any transform."""
    rejected: Counter[str] = field(default_factory=Counter)
    """Reports refused, by reason."""
    relays: RelayDedup = field(default_factory=RelayDedup)
    """The copies of one report relayed by several own vehicles (`RelayDedup`)."""
    _new_tracks: TokenBucket = field(default_factory=lambda: TokenBucket(NEW_TRACKS_PER_S, NEW_TRACK_BURST))

    def check_claim(self, *, lat_deg: float, lon_deg: float, alt_m: float, speed_m_s: float) -> str | None:
        """The reason to refuse a report from its raw fields (None: go on). Cheap (no
        transform): a flood is refused at a few microseconds a report."""
        values = (lat_deg, lon_deg, alt_m, speed_m_s)
        if not all(math.isfinite(v) for v in values) or abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
            return self._refuse("malformed")
        if speed_m_s > TRAFFIC_MAX_SPEED_M_S:
            return self._refuse("speed")
        # A flat-earth offset from the origin: within a percent over the few kilometres that
        # matter, and a report it puts well beyond range is beyond range (the exact check follows).
        lat0, lon0 = self.origin_lat_lon_deg
        dlon = (lon_deg - lon0 + 180.0) % 360.0 - 180.0
        east = math.radians(dlon) * _EARTH_RADIUS_M * math.cos(math.radians(lat0))
        north = math.radians(lat_deg - lat0) * _EARTH_RADIUS_M
        off = math.hypot(east - self.centre_enu_m[0], north - self.centre_enu_m[1])
        if off > 1.1 * (self.radius_m + TRAFFIC_RANGE_M) + 1000.0:
            return self._refuse("range")
        return None

    def admit_new_track(self, now_s: float) -> bool:
        """Whether a new address may take a track now (the NEW_TRACKS_PER_S bucket)."""
        if self._new_tracks.take(now_s):
            return True
        self._refuse("new_track_rate")
        return False

    def check_position(self, pos_enu_m: tuple[float, float, float]) -> str | None:
        """The reason to ignore a report at `pos_enu_m` (None: go on)."""
        if not all(math.isfinite(v) for v in pos_enu_m):
            return self._refuse("malformed")
        off = math.hypot(pos_enu_m[0] - self.centre_enu_m[0], pos_enu_m[1] - self.centre_enu_m[1])
        if off > self.radius_m + TRAFFIC_RANGE_M:
            return self._refuse("range")
        if abs(pos_enu_m[2] - self.flight_alt_m) > TRAFFIC_ALT_BAND_M:
            return self._refuse("altitude")
        return None

    def count(self, reason: str) -> str:
        """Count a refusal decided elsewhere (the own-address rule, the table's bound)."""
        return self._refuse(reason)

    def _refuse(self, reason: str) -> str:
        self.rejected[reason] += 1
        return reason


def own_claim_conflicts(
    claimed_enu_m: tuple[float, float], own_enu_m: np.ndarray | None, *, age_s: float, max_speed_m_s: float
) -> bool:
    """Whether a traffic report claiming an own vehicle's address puts it where its own
    telemetry (`own_enu_m`, `age_s` old) says it cannot be."""
    if own_enu_m is None:
        return False
    d = math.hypot(claimed_enu_m[0] - float(own_enu_m[0]), claimed_enu_m[1] - float(own_enu_m[1]))
    return d > OWN_CLAIM_TOLERANCE_M + max_speed_m_s * max(0.0, age_s)


def urgency_s(
    track_pos_enu_m: np.ndarray,
    track_vel_enu_m_s: np.ndarray,
    own_pos_enu_m: np.ndarray,
    *,
    reach_m: float,
    own_speed_m_s: float,
) -> float:
    """Time to possible contact of one track with the nearest own vehicle, s: the gap (centre
    distance less `reach_m`, the radii and margins) over the track's closing speed plus our
    own top speed (we may turn toward it). Smaller is more urgent; 0 inside the reach."""
    if own_pos_enu_m.size == 0:
        return math.inf
    p = own_pos_enu_m - track_pos_enu_m[None, :]
    dist = np.hypot(p[:, 0], p[:, 1])
    safe = np.where(dist > 0.0, dist, 1.0)
    closing = np.maximum(0.0, (p[:, 0] * track_vel_enu_m_s[0] + p[:, 1] * track_vel_enu_m_s[1]) / safe)
    gap = np.maximum(0.0, dist - reach_m)
    return float(np.min(gap / np.maximum(closing + own_speed_m_s, 1e-3)))


@dataclass(frozen=True)
class ReciprocityParams:
    """The reciprocity test's thresholds."""

    residual_m_s: float = 1.5
    """A velocity this far from the one its swarm's law predicts is evidence of non-cooperation
    (at least; `residual_fraction` of the swarm's max speed when larger), m/s. Generous: our
    estimate of another planner's command differs from its own by telemetry latency, the
    vehicles' response and their margins."""
    residual_fraction: float = 0.5
    suspect_after_s: float = 3.0
    """Evidence accumulated over this long (it decays as fast when the motion agrees) makes the
    vehicle non-cooperative, s."""
    trust_after_s: float = 15.0
    """A non-cooperative vehicle of a known swarm is trusted again after its motion agreed with
    its swarm's law for this long without a break, s."""
    overspeed_factor: float = 1.2
    """Faster than this times its swarm's max speed: non-cooperative at once (its swarm's law
    never commands that)."""


@dataclass
class _Evidence:
    predicted_m_s: np.ndarray
    """The swarm's law's velocity passed through the response lag, ENU m/s."""
    suspicion_s: float = 0.0
    agreeing_s: float = 0.0
    noncooperative: bool = False
    last_s: float | None = None


@dataclass
class ReciprocityTest:
    """Per foreign vehicle of a known swarm: does it do what its swarm's Algorithm 1 would?"""

    params: ReciprocityParams = field(default_factory=ReciprocityParams)
    _state: dict[int, _Evidence] = field(default_factory=dict)
    classified: Counter[int] = field(default_factory=Counter)
    """How often each address was classified non-cooperative."""

    def is_noncooperative(self, key: int) -> bool:
        state = self._state.get(key)
        return state is not None and state.noncooperative

    def observe(
        self,
        key: int,
        now_s: float,
        *,
        observed_m_s: np.ndarray,
        law_m_s: np.ndarray,
        max_speed_m_s: float,
        response_s: float,
    ) -> bool | None:
        """Take one step's evidence for `key`: its observed velocity and the velocity its swarm's
        law commands it now (our estimate); `response_s` the velocity loop's time constant.
        Returns True when it became non-cooperative, False when it was trusted again, None when
        nothing changed."""
        p = self.params
        state = self._state.get(key)
        if state is None:
            state = self._state[key] = _Evidence(predicted_m_s=np.array(observed_m_s, dtype=float))
        dt = 0.0 if state.last_s is None else min(1.0, max(0.0, now_s - state.last_s))
        state.last_s = now_s
        # A vehicle follows its command with a lag: compare with the command passed through it.
        blend = 1.0 if response_s <= 0.0 else min(1.0, dt / response_s)
        state.predicted_m_s = state.predicted_m_s + blend * (np.asarray(law_m_s, dtype=float) - state.predicted_m_s)
        speed = float(np.hypot(*observed_m_s))
        residual = float(np.hypot(*(np.asarray(observed_m_s) - state.predicted_m_s)))
        threshold = max(p.residual_m_s, p.residual_fraction * max_speed_m_s)
        if residual > threshold or speed > p.overspeed_factor * max_speed_m_s:
            state.suspicion_s += dt
            state.agreeing_s = 0.0
        else:
            state.suspicion_s = max(0.0, state.suspicion_s - dt)
            state.agreeing_s += dt
        if not state.noncooperative and (
            state.suspicion_s >= p.suspect_after_s or speed > p.overspeed_factor * max_speed_m_s
        ):
            state.noncooperative = True
            state.agreeing_s = 0.0
            self.classified[key] += 1
            return True
        if state.noncooperative and state.agreeing_s >= p.trust_after_s:
            state.noncooperative = False
            state.suspicion_s = 0.0
            return False
        return None

    def forget(self, key: int) -> None:
        self._state.pop(key, None)
