"""Traffic intake: ADSB_VEHICLE reports and observe feeds -> foreign tracks, and the tracks and
stale own vehicles -> the planner's other swarms and obstacles."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from bridge.flight.base import FlightParts
from bridge.flight.constants import LANDED_TRACK_ALT_M, LOST_STOP_RESPONSES, OBSTACLE_SPEED_M_S
from bridge.flight.state import (
    OwnVehicle,
    VehicleState,
)
from bridge.flight.tracking import TrackReport, TrackView
from bridge.flight.trust import MAX_TRACKS, MAX_TRACKS_PLANNED, own_claim_conflicts, urgency_s
from bridge.mavlink import codecs
from bridge.mavlink.link import Stamped, VehicleLink
from planner.algorithm import StepResult, SwarmParams

if TYPE_CHECKING:
    from bridge.flight.mission import VehicleTarget

LOG = logging.getLogger(__name__)

#: New tracks logged one by one up to this many (then every thousandth).
NEW_TRACK_LOGS = 50


@dataclass(frozen=True)
class PlannerOthers:
    """Everything a step plans around besides the own swarm, in the planner's terms: one
    entry per stand-in swarm (`params`, `(n, 2)` positions and velocities), with each
    vehicle's track address (None for an own vehicle we no longer control), and who among
    them is non-cooperative (`planner.params.NonCooperative`) with its extra radius."""

    params: list[SwarmParams] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    velocities: list[np.ndarray] = field(default_factory=list)
    keys: list[list[int | None]] = field(default_factory=list)
    noncooperative: list[np.ndarray] = field(default_factory=list)
    margin_m: list[np.ndarray] = field(default_factory=list)

    def add(
        self,
        params: SwarmParams,
        pos: np.ndarray,
        vel: np.ndarray,
        *,
        keys: list[int | None],
        flags: np.ndarray | None = None,
        margin_m: np.ndarray | None = None,
    ) -> None:
        n = pos.shape[0]
        self.params.append(params)
        self.positions.append(pos)
        self.velocities.append(vel)
        self.keys.append(keys)
        self.noncooperative.append(np.zeros(n, dtype=bool) if flags is None else flags)
        self.margin_m.append(np.zeros(n) if margin_m is None else margin_m)

    def __iter__(self) -> Iterator[tuple[SwarmParams, np.ndarray, np.ndarray]]:
        return iter(zip(self.params, self.positions, self.velocities))

    def __len__(self) -> int:
        return len(self.params)


class TrafficIntake(FlightParts):
    """`SwarmFlight`'s traffic part (it uses the flight's tracks and own vehicles)."""

    # --- traffic -------------------------------------------------------------------------
    def _on_traffic(self, link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None:
        """Called on a reader thread for every ADSB_VEHICLE: drop a copy another own vehicle
        already relayed, judge it (`bridge.flight.trust`), then update the track table.

        The cheap refusals come first (a copy, a claim that cannot be true, a flood of new
        addresses), then the transform (about 1 us) and the filter; all under the tracks lock,
        since nothing here waits."""
        report = stamped.value
        gate = self._traffic_gate
        with self._tracks_lock:
            self.report.traffic_reports[link.name] = self.report.traffic_reports.get(link.name, 0) + 1
            if gate.relays.is_copy(report, stamped.received_s):
                # Every own vehicle relays every broadcast it hears: one track update per report.
                self.report.traffic_duplicates += 1
                return
            if not report.has_position:
                gate.count("no_position")
                return
            if gate.check_claim(
                lat_deg=report.lat_deg, lon_deg=report.lon_deg, alt_m=report.alt_m, speed_m_s=report.hor_speed_m_s
            ):
                return
            # Identity by ICAO address only: callsigns are free text and may collide.
            target = self._names_by_icao.get(report.icao_address)
            held = self.tracks.latest(report.icao_address) is not None
            if not held and target is None and not gate.admit_new_track(stamped.received_s):
                return  # before the transform: a flood of new addresses is cheap to refuse
            pos = self.mission.frame.point_to_enu_m(report.lat_deg, report.lon_deg, report.alt_m)
            if gate.check_position(pos):
                return
            vn, ve = report.vel_ne_m_s
            track = TrackReport(
                key=report.icao_address,
                pos_enu_m=(pos[0], pos[1]),
                vel_enu_m_s=(ve, vn),
                alt_m=pos[2],
                t_s=stamped.received_s - report.tslc_s,
                source=link.name,
            )
            if target is not None and target.name in self._own_names:
                # Our own address: our own telemetry is authoritative, so traffic never moves an
                # own vehicle (a stale one is avoided where its telemetry last put it, grown by
                # how far it could have flown). A claim that conflicts with the telemetry is a
                # spoof, counted and reported.
                self._own_claim(target.name, track, stamped.received_s)
                return
            if not held and target is None and not self._room_for(track):
                gate.count("table_full")
                return
            if not held:
                self._note_new_track(report.icao_address, target, link.name)
            self._track_swarm[report.icao_address] = target.swarm if target is not None else None
            self.tracks.update(track)

    def _note_new_track(self, icao: int, target: VehicleTarget | None, via: str) -> None:
        """Count a new track and log it (the tracks lock held); bounded: a flood of addresses
        must not flood the log (one by one up to NEW_TRACK_LOGS, then every thousandth)."""
        self.report.tracks_seen += 1
        if self.report.tracks_seen <= NEW_TRACK_LOGS or self.report.tracks_seen % 1000 == 0:
            who = f"{target.name} of swarm {target.swarm}" if target else "unidentified: non-cooperative"
            self._log("new track %06X (%s) via %s (%d tracks seen)", icao, who, via, self.report.tracks_seen)

    def _own_claim(self, name: str, track: TrackReport, received_s: float) -> None:
        """A report with an own vehicle's address (the tracks lock held): ignored; counted as
        spoofing when it puts the vehicle where its telemetry says it is not."""
        own = next((o for o in self._own if o.target.name == name), None)
        if own is None or own.last_pos_enu_m is None:
            return
        age_s = received_s - (own.last_fresh_s if own.last_fresh_s is not None else received_s)
        if own_claim_conflicts(
            track.pos_enu_m, own.last_pos_enu_m, age_s=age_s, max_speed_m_s=self.mission.own_params.max_speed_m_s
        ):
            self._traffic_gate.count("own_address_spoofed")
            if name not in self._spoof_warned:
                self._spoof_warned.add(name)
                self._event(
                    "warning",
                    f"traffic report with {name}'s own address {track.key:06X} puts it "
                    f"{float(np.hypot(track.pos_enu_m[0] - own.last_pos_enu_m[0], track.pos_enu_m[1] - own.last_pos_enu_m[1])):.0f} m "
                    f"from its telemetry: spoofed, ignored (counted in traffic_rejected)",
                )

    def _room_for(self, track: TrackReport) -> bool:
        """A new address no mission vehicle has, while the unknown aircraft fill their share of
        the table (the tracks lock held): it replaces the unknown track farthest from the area if
        it is nearer (a flood of far addresses cannot keep a near aircraft out), else it is
        refused. The mission's own aircraft always have room: they are bounded by the mission,
        and a cap over them hid 11 of 75 foreign vehicles of a 4 x 25 flight from each planner
        (a ground-truth contact)."""
        keys = [k for k in self.tracks.keys if k not in self._names_by_icao]
        if len(keys) < MAX_TRACKS:
            return True
        centre = self._traffic_gate.centre_enu_m
        off = {k: _off_m(r.pos_enu_m, centre) for k in keys if (r := self.tracks.latest(k)) is not None}
        far_key = max(off, key=lambda k: (off[k], k))
        if off[far_key] <= _off_m(track.pos_enu_m, centre):
            return False
        self.tracks.forget(far_key)
        self._track_swarm.pop(far_key, None)
        self._reciprocity.forget(far_key)
        self._traffic_gate.count("evicted")
        return True

    def _obstacles(self, now_s: float, active: list[OwnVehicle]) -> PlannerOthers:
        """Foreign swarms (grouped by mission swarm, their non-cooperative members flagged),
        the unidentified aircraft (non-cooperative, the most urgent MAX_TRACKS_PLANNED) and the
        stand-alone static obstacles, for the planner."""
        with self._tracks_lock:
            views = self.tracks.views(now_s)
            live = {v.key for v in views}
            for key in [k for k in self._track_swarm if k not in live and self.tracks.latest(k) is None]:
                del self._track_swarm[key]  # dropped by the table
                self._reciprocity.forget(key)
            swarm_of = dict(self._track_swarm)
        own_positions = np.array([o.last_pos_enu_m for o in active])
        match_m = self.settings.own_report_match_m or self.mission.own_params.radius_m
        params_by_name = {s.name: s for s in self.mission.swarms}
        by_swarm: dict[str, list[TrackView]] = {}
        intruders: list[TrackView] = []
        loners: list[TrackView] = []
        for view in views:
            swarm = swarm_of.get(view.key)
            if swarm == self.mission.own:
                continue
            if swarm is None:
                # Unidentified: if it sits on one of our own vehicles it is that vehicle.
                d = np.linalg.norm(own_positions - np.array(view.pos_enu_m), axis=1)
                if d.size and float(d.min()) < match_m:
                    continue
                (loners if view.stale else intruders).append(view)
            elif view.stale or (view.alt_m is not None and view.alt_m < LANDED_TRACK_ALT_M):
                # Stale, or on the ground (landed, perhaps disarmed): it will not do its share of
                # the avoidance its swarm's planner would, so it is a static obstacle avoided in full.
                loners.append(view)
            else:
                by_swarm.setdefault(swarm, []).append(view)
        out = PlannerOthers()
        response_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        latency_s = self._latency_s()
        own_model = self.mission.margin_model(self.mission.own)

        def nc_margin(view: TrackView) -> float:
            # Where it will be is a prediction from its last report: its uncertainty, and how
            # far it flies while the report travels and while we respond.
            speed = math.hypot(*view.vel_enu_m_s)
            return own_model.noise_m(view.pos_sigma_m) + speed * (latency_s + response_s)

        for name in [s.name for s in self.mission.swarms if s.name in by_swarm]:
            group = by_swarm[name]
            declared = params_by_name[name]
            flags = np.array([self._reciprocity.is_noncooperative(v.key) for v in group], dtype=bool)
            # Their margin from the oldest report of the group (positions are dead-reckoned);
            # the speed margin from the cooperative members only, bounded by the swarm's own max
            # speed: no single report sets it (a faster member is non-cooperative, margined alone).
            speeds = [min(math.hypot(*v.vel_enu_m_s), declared.max_speed_m_s) for v, f in zip(group, flags) if not f]
            margin = self._margin_m(
                name,
                now_s,
                max(v.age_s for v in group),
                speed_m_s=max(speeds, default=0.0),
                sigma_m=max(v.pos_sigma_m for v in group),
            )
            out.add(
                replace(declared, safety_margin_m=margin),
                np.array([v.pos_enu_m for v in group]),
                np.array([v.vel_enu_m_s for v in group]),
                keys=[v.key for v in group],
                flags=flags,
                margin_m=np.array([nc_margin(v) if f else 0.0 for v, f in zip(group, flags)]),
            )
        foreign_radius = max(
            (s.radius_m for s in self.mission.swarms if s.name != self.mission.own),
            default=self.mission.own_params.radius_m,
        )
        if intruders:
            own_speed = self.mission.own_params.max_speed_m_s
            reach = foreign_radius + self.mission.own_params.radius_m
            urgent = sorted(
                intruders,
                key=lambda v: (
                    urgency_s(
                        np.array(v.pos_enu_m),
                        np.array(v.vel_enu_m_s),
                        own_positions,
                        reach_m=reach,
                        own_speed_m_s=own_speed,
                    ),
                    v.key,
                ),
            )
            kept, skipped = urgent[:MAX_TRACKS_PLANNED], len(urgent) - MAX_TRACKS_PLANNED
            if skipped > 0:
                self.report.traffic_not_planned += skipped
            fastest = max(math.hypot(*v.vel_enu_m_s) for v in kept)
            out.add(
                SwarmParams(
                    name="traffic",
                    radius_m=foreign_radius,
                    max_speed_m_s=max(OBSTACLE_SPEED_M_S, fastest),
                    gain=1.0,
                ),
                np.array([v.pos_enu_m for v in kept]),
                np.array([v.vel_enu_m_s for v in kept]),
                keys=[v.key for v in kept],
                flags=np.ones(len(kept), dtype=bool),
                margin_m=np.array([nc_margin(v) for v in kept]),
            )
        for view in loners:
            known = swarm_of.get(view.key)
            radius = params_by_name[known].radius_m if known else foreign_radius
            # Stale: the inflation (max speed x age) covers the age; noise and fixed margin on top.
            noise = self.mission.margin_model(known).noise_m(view.pos_sigma_m) if known else 0.0
            out.add(
                _obstacle_params(f"track-{view.key:06X}", radius, view.inflation_m + noise),
                np.array([view.pos_enu_m]),
                np.zeros((1, 2)),
                keys=[view.key],
            )
        for own in self._own:
            if (
                own.state in (VehicleState.STALE, VehicleState.REJOINING, VehicleState.WARMING, VehicleState.FAILED)
                and own.last_pos_enu_m is not None
            ):
                # An own vehicle we no longer control: where its own telemetry last put it,
                # inflated by how far it could have flown since (it should be holding, but nobody
                # has confirmed that). Traffic reports never place it (they may be spoofed).
                age_s = now_s - (own.last_fresh_s or now_s)
                inflation = min(
                    self.mission.own_params.max_speed_m_s * min(age_s, self._lost_flight_bound_s()),
                    self.tracks.params.max_inflation_m,
                )
                sigma = own.kf.position_sigma_m(own.kf.t_s) if own.kf.t_s is not None else 0.0  # = kf.started
                inflation += self.mission.margin_model(self.mission.own).noise_m(sigma)
                out.add(
                    _obstacle_params(f"own-{own.target.name}", self.mission.own_params.radius_m, inflation),
                    np.array([own.last_pos_enu_m]),
                    np.zeros((1, 2)),
                    keys=[None],
                )
        return out

    def _test_reciprocity(self, now_s: float, others: PlannerOthers, step: StepResult) -> None:
        """After a step: each foreign vehicle of a known swarm against its swarm's law (the
        step's estimate of its command; for one already flagged, its Lloyd velocity, since the
        step flies it at its observed velocity). Index 0 of the step is the own swarm."""
        response_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        known = {s.name for s in self.mission.swarms}
        for g, params in enumerate(others.params):
            if params.name not in known:
                continue
            estimate = step.velocities_enu_m_s[g + 1]
            preferred = step.preferred_enu_m_s[g + 1]
            for k, key in enumerate(others.keys[g]):
                if key is None:
                    continue
                flagged = bool(others.noncooperative[g][k])
                law = preferred[k] if flagged or estimate is None else estimate[k]
                changed = self._reciprocity.observe(
                    key,
                    now_s,
                    observed_m_s=others.velocities[g][k],
                    law_m_s=np.asarray(law),
                    max_speed_m_s=params.max_speed_m_s,
                    response_s=response_s,
                )
                if changed is not None:
                    target = self._names_by_icao.get(key)
                    who = target.name if target is not None else f"{key:06X}"
                    if changed:
                        self.report.noncooperative_tracks[who] = self.report.noncooperative_tracks.get(who, 0) + 1
                        self._event(
                            "warning",
                            f"{who} does not follow swarm {params.name}'s law: non-cooperative, avoided in full",
                        )
                    else:
                        self._event("info", f"{who} follows swarm {params.name}'s law again: cooperative")

    def _lost_flight_bound_s(self) -> float:
        """How long an own vehicle may go on flying after its last fresh telemetry, s: we stream
        its setpoints until it is stale (`stale_after_s`), its autopilot follows the last one
        until its own setpoint-loss failsafe (the mission's `offboard_loss_timeout_s`, uploaded
        and read back by the preflight: PX4's COM_OF_LOSS_T; ArduCopter's GUID_TIMEOUT is
        shorter), and it then stops within `LOST_STOP_RESPONSES` response times. With the
        "return" action its autopilot flies it home, anywhere: no bound (inf). Without this
        bound the obstacle grew at max speed for as long as the vehicle was silent (a 72 m disc
        after 36 s), and the swarm fled it out of the area into a squeeze (the silent-vehicle
        fault case: contact inside S2)."""
        if self.mission.offboard_loss_action == "return":
            return math.inf
        response_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        return self.settings.stale_after_s + self.mission.offboard_loss_timeout_s + LOST_STOP_RESPONSES * response_s


def _off_m(pos_enu_m: tuple[float, float], centre_enu_m: tuple[float, float]) -> float:
    return math.hypot(pos_enu_m[0] - centre_enu_m[0], pos_enu_m[1] - centre_enu_m[1])


def _obstacle_params(name: str, radius_m: float, inflation_m: float) -> SwarmParams:
    """A one-vehicle stand-in swarm that the planner assumes stays put, its radius inflated."""
    return SwarmParams(
        name=name,
        radius_m=radius_m,
        max_speed_m_s=OBSTACLE_SPEED_M_S,
        gain=1.0,
        safety_margin_m=float(max(0.0, inflation_m)),
    )
