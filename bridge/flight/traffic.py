"""Traffic intake: ADSB_VEHICLE reports and observe feeds -> foreign tracks, and the tracks and
stale own vehicles -> the planner's other swarms and obstacles."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from bridge.flight.base import FlightParts
from bridge.flight.constants import (
    LANDED_TRACK_ALT_M,
    OBSTACLE_SPEED_M_S,
    TRAFFIC_ENU_MEMO,
)
from bridge.flight.state import (
    OwnVehicle,
    VehicleState,
)
from bridge.flight.tracking import TrackReport, TrackView
from bridge.mavlink import codecs
from bridge.mavlink.link import Stamped, VehicleLink
from planner.algorithm import SwarmParams

LOG = logging.getLogger(__name__)


class TrafficIntake(FlightParts):
    """`SwarmFlight`'s traffic part (it uses the flight's tracks and own vehicles)."""

    # --- traffic -------------------------------------------------------------------------
    def _on_traffic(self, link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None:
        """Called on a reader thread for every ADSB_VEHICLE: update the track table."""
        report = stamped.value
        if not report.has_position:
            return
        # Identity by ICAO address only: callsigns are free text and may collide.
        target = self._names_by_icao.get(report.icao_address)
        swarm = target.swarm if target is not None else None
        own_vehicle = target is not None and target.name in self._own_names
        pos = self._traffic_enu_m(report.lat_deg, report.lon_deg, report.alt_m)
        vn, ve = report.vel_ne_m_s
        track = TrackReport(
            key=report.icao_address,
            pos_enu_m=(float(pos[0]), float(pos[1])),
            vel_enu_m_s=(ve, vn),
            alt_m=float(pos[2]),
            t_s=stamped.received_s - report.tslc_s,
            source=link.name,
        )
        with self._tracks_lock:
            self.report.traffic_reports[link.name] = self.report.traffic_reports.get(link.name, 0) + 1
            if own_vehicle:
                # Our own vehicle heard by a sibling's receiver: not planned from (its own
                # telemetry is fresher), but where it is if its link goes quiet.
                self._own_tracks.update(track)
                return
            if report.icao_address not in self._track_swarm:
                self.report.tracks_seen += 1
                who = f"{target.name} of swarm {swarm}" if target else "unidentified"
                self._log("new track %06X (%s) via %s", report.icao_address, who, link.name)
            self._track_swarm[report.icao_address] = swarm
            self.tracks.update(track)

    def _traffic_enu_m(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """A traffic report's position in mission ENU, memoised: every own receiver relays the
        same broadcast of another aircraft, and pyproj's transform of one point was the largest
        cost of a swarm process on real PX4 (13 % of its CPU at 68 reports/s per vehicle)."""
        key = (lat_deg, lon_deg, alt_m)
        with self._enu_memo_lock:
            pos = self._enu_memo.get(key)
        if pos is None:
            e, n, u = (float(x) for x in self.mission.frame.geodetic_to_enu(lat_deg, lon_deg, alt_m))
            pos = (e, n, u)
            with self._enu_memo_lock:
                self._enu_memo[key] = pos
                while len(self._enu_memo) > TRAFFIC_ENU_MEMO:
                    self._enu_memo.popitem(last=False)
        return pos

    def _obstacles(self, now_s: float, active: list[OwnVehicle]) -> list[tuple[SwarmParams, np.ndarray, np.ndarray]]:
        """Foreign swarms (grouped by mission swarm) and stand-alone obstacles for the planner."""
        with self._tracks_lock:
            views = self.tracks.views(now_s)
            swarm_of = dict(self._track_swarm)
        own_positions = np.array([o.last_pos_enu_m for o in active])
        match_m = self.settings.own_report_match_m or self.mission.own_params.radius_m
        by_swarm: dict[str, list[TrackView]] = {}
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
                loners.append(view)
            elif view.stale or (view.alt_m is not None and view.alt_m < LANDED_TRACK_ALT_M):
                # Stale, or on the ground (landed, perhaps disarmed): it will not do its share of
                # the avoidance its swarm's planner would, so it is a static obstacle avoided in full.
                loners.append(view)
            else:
                by_swarm.setdefault(swarm, []).append(view)
        out: list[tuple[SwarmParams, np.ndarray, np.ndarray]] = []
        params_by_name = {s.name: s for s in self.mission.swarms}
        for name in [s.name for s in self.mission.swarms if s.name in by_swarm]:
            group = by_swarm[name]
            # Their margin from the oldest report of the group (positions are dead-reckoned).
            margin = self._margin_m(
                name,
                now_s,
                max(v.age_s for v in group),
                speed_m_s=max(math.hypot(*v.vel_enu_m_s) for v in group),
                sigma_m=max(v.pos_sigma_m for v in group),
            )
            out.append(
                (
                    replace(params_by_name[name], safety_margin_m=margin),
                    np.array([v.pos_enu_m for v in group]),
                    np.array([v.vel_enu_m_s for v in group]),
                )
            )
        foreign_radius = max(
            (s.radius_m for s in self.mission.swarms if s.name != self.mission.own),
            default=self.mission.own_params.radius_m,
        )
        for view in loners:
            known = swarm_of.get(view.key)
            radius = params_by_name[known].radius_m if known else foreign_radius
            # Stale: the inflation (max speed x age) covers the age; noise and fixed margin on top.
            noise = self.mission.margin_model(known).noise_m(view.pos_sigma_m) if known else 0.0
            out.append(
                (
                    _obstacle_params(f"track-{view.key:06X}", radius, view.inflation_m + noise),
                    np.array([view.pos_enu_m]),
                    np.zeros((1, 2)),
                )
            )
        with self._tracks_lock:
            own_views = {v.key: v for v in self._own_tracks.views(now_s)}
        for own in self._own:
            if (
                own.state in (VehicleState.STALE, VehicleState.REJOINING, VehicleState.WARMING, VehicleState.FAILED)
                and own.last_pos_enu_m is not None
            ):
                # An own vehicle we no longer control: where its siblings' receivers last heard
                # it if that is fresher than its own telemetry, inflated by how far it could
                # have flown since (it should be holding, but nobody has confirmed that).
                age_s = now_s - (own.last_fresh_s or now_s)
                pos = own.last_pos_enu_m
                heard = own_views.get(own.target.icao_address) if own.target.icao_address is not None else None
                if heard is not None and heard.age_s < age_s:
                    age_s, pos = heard.age_s, np.array(heard.pos_enu_m)
                inflation = min(self.mission.own_params.max_speed_m_s * age_s, self.tracks.params.max_inflation_m)
                sigma = own.kf.position_sigma_m(own.kf.t_s) if own.kf.t_s is not None else 0.0  # = kf.started
                inflation += self.mission.margin_model(self.mission.own).noise_m(sigma)
                out.append(
                    (
                        _obstacle_params(f"own-{own.target.name}", self.mission.own_params.radius_m, inflation),
                        np.array([pos]),
                        np.zeros((1, 2)),
                    )
                )
        return out


def _obstacle_params(name: str, radius_m: float, inflation_m: float) -> SwarmParams:
    """A one-vehicle stand-in swarm that the planner assumes stays put, its radius inflated."""
    return SwarmParams(
        name=name,
        radius_m=radius_m,
        max_speed_m_s=OBSTACLE_SPEED_M_S,
        gain=1.0,
        safety_margin_m=float(max(0.0, inflation_m)),
    )
