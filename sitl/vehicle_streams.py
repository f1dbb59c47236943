"""`SimVehicle`'s telemetry part: the streams due at each tick (intervals that
MAV_CMD_SET_MESSAGE_INTERVAL changes), the replies queued by the handlers, and what the messages
report: position with its noise, the velocity estimate, landed state, health, the battery."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sitl import messages, px4
from sitl.geodesy import GeodeticPoint
from sitl.kinematics import Vec3
from sitl.link import Message
from sitl.px4 import SensorBit
from sitl.vehicle_parts import (
    ARMED_GROUND_CURRENT_A,
    BATTERY_ENDURANCE_S,
    CELL_EMPTY_V,
    CELL_FULL_V,
    HOVER_CURRENT_A,
    IDLE_CURRENT_A,
    LAND_DETECT_DELAY_S,
    MIN_REPORTED_GPS_ACCURACY_M,
    N_CELLS,
    VehicleParts,
)


class VehicleStreams(VehicleParts):
    """The telemetry `SimVehicle` sends (a part of it: `sitl.vehicle_parts`)."""

    # --- telemetry -----------------------------------------------------------------------

    def telemetry(self, now_s: float) -> list[Message]:
        """Replies queued by handlers plus every stream that is due at `now_s`."""
        out = self._pending
        self._pending = []
        position_due = False
        for msg_id, interval_s in self.intervals_s.items():
            due = self._next_due_s.get(msg_id, now_s)
            if now_s + 1e-9 >= due:
                if (
                    msg_id
                    in (
                        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                        mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
                    )
                    and not position_due
                ):
                    position_due = True
                    self._draw_noise()
                out.append(self._builders[msg_id]())
                nxt = due + interval_s
                self._next_due_s[msg_id] = nxt if nxt > now_s else now_s + interval_s
        if self._reboot_pending:
            self._reboot_pending = False
            self._reboot(now_s)
        return out

    def _draw_noise(self) -> None:
        sigma = self.config.faults.pos_noise_m
        if sigma > 0.0:
            n = self._rng.normal(0.0, sigma, 3)
            self._noise_ned_m = (float(n[0]), float(n[1]), float(n[2]))

    def _reported_ned(self) -> Vec3:
        p, n = self.state.pos_ned_m, self._noise_ned_m
        return (p[0] + n[0], p[1] + n[1], p[2] + n[2])

    def _reported_geo(self) -> GeodeticPoint:
        if self.config.faults.pos_noise_m > 0.0:
            return self.frame.to_geodetic(self._reported_ned())
        return self._geodetic_now()

    def _landed_state(self) -> px4.LandedState:
        if self.state.landed:
            # PX4's land detector says ON_GROUND a while after touchdown; until then: LANDING.
            since = self.landed_since_s
            if since is None or self.time_s - since >= LAND_DETECT_DELAY_S or not self.armed:
                return px4.LandedState.ON_GROUND
            return px4.LandedState.LANDING
        if self.mode == px4.TAKEOFF:
            return px4.LandedState.TAKEOFF
        if self.mode == px4.LAND or (self.mode == px4.RTL and math.hypot(*self.state.pos_ned_m[:2]) < 0.5):
            return px4.LandedState.LANDING
        return px4.LandedState.IN_AIR

    def _heartbeat(self) -> Message:
        return messages.heartbeat(self.mode, self.armed)

    def _health_bits(self) -> int:
        bits = px4.ALL_SENSORS
        if self.config.faults.refuse_arm:
            bits &= ~SensorBit.PREARM_CHECK
        return int(bits)

    def _battery_voltage_v(self) -> float:
        return N_CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.battery_frac)

    def _current_a(self) -> float:
        if not self.armed:
            return IDLE_CURRENT_A
        return HOVER_CURRENT_A if not self.state.landed else ARMED_GROUND_CURRENT_A

    def _sys_status(self) -> Message:
        return messages.sys_status(
            self._health_bits(),
            voltage_v=self._battery_voltage_v(),
            current_a=self._current_a(),
            remaining_frac=self.battery_frac,
        )

    def _extended_sys_state(self) -> Message:
        return messages.extended_sys_state(self._landed_state())

    def _attitude(self) -> Message:
        return messages.attitude(
            self.time_boot_ms, yaw_rad=self.state.yaw_rad, accel_ned_m_s2=self.state.accel_ned_m_s2
        )

    def _local_position_ned(self) -> Message:
        return messages.local_position_ned(
            self.time_boot_ms, pos_ned_m=self._reported_ned(), vel_ned_m_s=self.reported_vel_ned_m_s()
        )

    def _global_position_int(self) -> Message:
        return messages.global_position_int(
            self.time_boot_ms,
            point=self._reported_geo(),
            home_alt_amsl_m=self.home.alt_amsl_m,
            vel_ned_m_s=self.reported_vel_ned_m_s(),
            yaw_rad=self.state.yaw_rad,
        )

    def _gps_raw_int(self) -> Message:
        return messages.gps_raw_int(
            int(self.time_s * 1e6),
            point=self._reported_geo(),
            vel_ned_m_s=self.state.vel_ned_m_s,
            accuracy_m=max(self.config.faults.pos_noise_m, MIN_REPORTED_GPS_ACCURACY_M),
        )

    def _home_position(self) -> Message:
        return messages.home_position(self.home, time_usec=int(self.time_s * 1e6))

    def _battery_status(self) -> Message:
        return messages.battery_status(
            voltage_v=self._battery_voltage_v(),
            current_a=self._current_a(),
            remaining_frac=self.battery_frac,
            capacity_mah=self.params["BAT1_CAPACITY"],
            endurance_s=BATTERY_ENDURANCE_S,
        )

    def _autopilot_version(self) -> Message:
        return messages.autopilot_version(self.system_id)

    def _system_time(self) -> Message:
        return messages.system_time(self.time_boot_ms)

    def _vfr_hud(self) -> Message:
        return messages.vfr_hud(
            vel_ned_m_s=self.reported_vel_ned_m_s(),
            yaw_rad=self.state.yaw_rad,
            alt_amsl_m=self._geodetic_now().alt_amsl_m,
            armed=self.armed,
        )
