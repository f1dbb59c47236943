"""`SimVehicle`'s geofence part: PX4 v1.17's navigator check (`Navigator::geofence_breach_check`)
and the commander's reaction to it (`GeofenceChecks`, failsafe.cpp's GF_ACTION), on the fence
the mission protocol stored (`sitl.mission_store`, `sitl.geofence`).

Every `CHECK_INTERVAL_S` the vehicle's position (with GF_PREDICT = 1 the point it would brake to,
and its height plus the vertical braking distance) is tested against the fence's areas and
GF_MAX_HOR_DIST / GF_MAX_VER_DIST. When a breach begins while armed and in the air, after
`REACTION_S`, GF_ACTION acts once (PX4's failsafe fires on the breach's rising edge; a client's
mode change afterwards is the user taking over, and it stays until the breach clears and starts
again): 1 a STATUSTEXT only, 2 AUTO.LOITER where the navigator put its loiter point, 3 AUTO.RTL,
4 termination (a disarm here: the vehicle falls), 5 AUTO.LAND; every action but 0 says PX4's
"Geofence violation: ..." text. Disarmed, a breach with GF_ACTION not 0 refuses arming.
PX4 v1.17 sets no geofence bit in SYS_STATUS (measured, with and without a fence, breached or
not), so neither does this.
"""

from __future__ import annotations

import math
from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink2

from sitl import px4
from sitl.geofence import CHECK_INTERVAL_S, Breach, braking_distance_m, waypoint_from_bearing
from sitl.mission_store import MissionType
from sitl.vehicle_parts import VehicleParts

#: From the check that finds a breach to the mode change (s): PX4's commander acts on the next
#: geofence_result it reads. Fitted: PX4 v1.17 SIH switched to AUTO.LOITER 0.09-0.46 s (five
#: runs) after its true position crossed the edge at 1.7-1.9 m/s, the check's 0.2 s period and
#: its estimate's offset from the truth included; this gives 0.2-0.35 s.
REACTION_S = 0.15


class GfAction(IntEnum):
    """GF_ACTION (PX4 v1.17; default 2)."""

    NONE = 0
    WARNING = 1
    HOLD = 2
    RETURN = 3
    TERMINATE = 4
    LAND = 5


class VehicleFence(VehicleParts):
    """What `SimVehicle` does with its geofence (a part of it: `sitl.vehicle_parts`)."""

    def _reset_fence_state(self) -> None:
        self.fence_breach = Breach()
        self._fence_generation = -1
        self._last_fence_check_s: float | None = None
        self._fence_breach_since_s: float | None = None
        self._fence_acted = False
        self._fence_loiter_ned_m: tuple[float, float, float] | None = None

    def _reload_fence(self) -> None:
        """The fence changed (an upload or a clear): PX4's Geofence::run loads it again."""
        self._fence_generation = self.missions.generation
        flying = self.armed and not self.state.landed and int(self.params["GF_ACTION"]) != GfAction.NONE
        here = self._geodetic_now()
        self.geofence.load(
            self.missions.items(MissionType.FENCE),
            home_deg=(self.home.lat_deg, self.home.lon_deg),
            position_deg=(here.lat_deg, here.lon_deg) if flying else None,
            text=lambda t: self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, t),
        )

    def _test_point(self) -> tuple[float, float, float, float, float]:
        """(lat, lon, alt AMSL) the check tests, and the horizontal braking distance and bearing."""
        here = self._geodetic_now()
        vn, ve, vd = self.reported_vel_ned_m_s()
        speed = math.hypot(vn, ve)
        bearing = math.atan2(ve, vn)
        p = self.params
        brake_m = (
            braking_distance_m(
                speed,
                accel_delay_m_s2=max(p["MPC_ACC_HOR"], p["MPC_ACC_HOR_MAX"]),
                accel_m_s2=p["MPC_ACC_HOR"],
                jerk_m_s3=p["MPC_JERK_AUTO"],
            )
            + CHECK_INTERVAL_S * speed
        )
        if int(p["GF_PREDICT"]) != 1:
            return here.lat_deg, here.lon_deg, here.alt_amsl_m, brake_m, bearing
        climb = -vd
        vertical_m = braking_distance_m(
            abs(climb),
            accel_delay_m_s2=max(p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"]),
            accel_m_s2=p["MPC_ACC_DOWN_MAX"] if climb > 0 else p["MPC_ACC_UP_MAX"],
            jerk_m_s3=p["MPC_JERK_AUTO"],
        ) + CHECK_INTERVAL_S * abs(climb)
        lat, lon = waypoint_from_bearing(here.lat_deg, here.lon_deg, bearing, brake_m)
        return lat, lon, here.alt_amsl_m + math.copysign(vertical_m, climb), brake_m, bearing

    def _check_geofence(self, now_s: float) -> None:
        """The navigator's check at its rate, and the commander's reaction."""
        if self._fence_generation != self.missions.generation:
            self._reload_fence()
        if self._last_fence_check_s is None or now_s - self._last_fence_check_s > CHECK_INTERVAL_S:
            self._last_fence_check_s = now_s
            lat, lon, alt, brake_m, bearing = self._test_point()
            home = (self.home.lat_deg, self.home.lon_deg, self.home.alt_amsl_m)
            breach = self.geofence.check(
                lat,
                lon,
                alt,
                home=home,
                max_hor_dist_m=self.params["GF_MAX_HOR_DIST"],
                max_ver_dist_m=self.params["GF_MAX_VER_DIST"],
            )
            if breach.any and not self.fence_breach.any:
                self._fence_breach_since_s = now_s
                self._fence_acted = False
                self._fence_loiter_ned_m = self._loiter_point(brake_m, bearing)
            elif not breach.any:
                self._fence_breach_since_s = None
            self.fence_breach = breach
        since = self._fence_breach_since_s
        if since is not None and not self._fence_acted and now_s - since >= REACTION_S:
            self._fence_acted = True
            if self.armed and not self.state.landed:
                self._take_gf_action(now_s)

    def _loiter_point(self, brake_m: float, bearing_rad: float) -> tuple[float, float, float]:
        """Where the navigator puts the loiter of a Hold: the position (GF_PREDICT 0: where the
        mode changes, which is where PX4 v1.17 settled; see `_take_gf_action`); with GF_PREDICT 1 the braking point along the track (PX4's generateLoiterPointForMultirotor
        without its search for the fence: a loiter point short of the edge by twice the braking
        distance from rest)."""
        n, e, d = self.state.pos_ned_m
        if int(self.params["GF_PREDICT"]) != 1:
            return (n, e, d)
        return (n + brake_m * math.cos(bearing_rad), e + brake_m * math.sin(bearing_rad), d)

    def _take_gf_action(self, now_s: float) -> None:
        action = int(self.params["GF_ACTION"])
        if action == GfAction.NONE:
            return
        for text in self.fence_breach.texts():
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, text)
        self.events.geofence_breaches += 1
        if action == GfAction.WARNING:
            return
        self.setpoint = None if self.mode == px4.OFFBOARD else self.setpoint
        if action == GfAction.HOLD:
            self._set_mode(px4.HOLD, now_s)  # holds where it is now (PX4 settled 0.75-1.05 m in)
            if int(self.params["GF_PREDICT"]) == 1 and self._fence_loiter_ned_m is not None:
                self.hold_ned_m = self._fence_loiter_ned_m
        elif action == GfAction.RETURN:
            self._set_mode(px4.RTL, now_s)
        elif action == GfAction.LAND:
            self._set_mode(px4.LAND, now_s)
            self.hold_ned_m = self._hold_point()
        elif action == GfAction.TERMINATE:
            self._set_mode(px4.HOLD, now_s)
            self._disarm(now_s)

    def _fence_refuses_arming(self) -> bool:
        """PX4's pre-arm geofence check: a breach now, with GF_ACTION not 0."""
        if int(self.params["GF_ACTION"]) == GfAction.NONE or not self.fence_breach.any:
            return False
        for text in self.fence_breach.texts():
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, text)
        return True
