"""One simulated PX4 vehicle: modes, arming, offboard rules, commands, parameters, telemetry.

The MAVLink side of a vehicle, in PX4's conventions, around the pure kinematic model
(`sitl.kinematics.step`). The simulator's event loop calls `handle(msg, addr, now_s)` for every
inbound message, `physics(now_s, dt_s)` at the fixed physics rate and `telemetry(now_s)` after
each physics tick; the returned messages go out through the vehicle's `UdpLink`.

Inbound dispatch is a table from message type to handler; an unknown type warns once; a handler
that raises is logged and the loop goes on.

`SimVehicle` is made of parts, one job each (`sitl.vehicle_parts` declares what they share and
holds the constants): this module has its state, physics and mode rules (failsafes, takeoff,
landing, disarming, the battery's drain); `sitl.vehicle_inbound.VehicleInbound` the inbound
messages, commands, setpoints and parameters; `sitl.vehicle_streams.VehicleStreams` the
telemetry streams.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl import px4
from sitl.geodesy import GeodeticPoint, LocalFrame
from sitl.kinematics import Behaviour, Command, KinematicParams, Vec3, VehicleState, step
from sitl.link import Address, Message
from sitl.manifest import VehicleConfig
from sitl.geofence import Geofence
from sitl.mission_store import MissionServer
from sitl.px4 import MavResult, Px4Mode
from sitl.vehicle_inbound import VehicleInbound
from sitl.vehicle_parts import (
    BATTERY_ENDURANCE_S,
    GROUND_DRAIN_FACTOR,
    LAND_DETECT_DELAY_S,
    REBOOT_DURATION_S,
    TAKEOFF_DELAY_S,
    TAKEOFF_DONE_TOL_M,
    TAKEOFF_HOLD_SHORT_M,
)
from sitl.vehicle_fence import VehicleFence
from sitl.vehicle_streams import VehicleStreams

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class TruthSample:
    """Ground truth of one vehicle, independent of what it reports over MAVLink."""

    time_s: float
    """Simulation time (s) since the simulator started."""
    system_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: Vec3
    """Position in the vehicle's own local NED frame (origin: its home), m."""
    vel_ned_m_s: Vec3
    yaw_rad: float
    mode: str
    """PX4 mode name, e.g. 'OFFBOARD', 'AUTO.LOITER'."""
    armed: bool
    landed: bool


@dataclass
class VehicleEvents:
    """Things a test may want to count (mutable counters)."""

    offboard_denied: int = 0
    offboard_failsafes: int = 0
    last_failsafe_s: float | None = None
    arm_denied: int = 0
    modes_refused: int = 0
    setpoints: int = 0
    setpoints_ignored: int = 0
    handler_errors: int = 0
    reboots: int = 0
    geofence_breaches: int = 0


class SimVehicle(VehicleInbound, VehicleStreams, VehicleFence):
    """A PX4 stand-in. Single-threaded: only the simulator's loop calls it."""

    def __init__(
        self,
        config: VehicleConfig,
        *,
        rng: np.random.Generator,
        telemetry_rate_hz: float,
        start_s: float = 0.0,
    ) -> None:
        self.config = config
        self.system_id = config.system_id
        self.frame = LocalFrame(config.home)
        self.home = config.home
        self._rng = rng
        self.kin = KinematicParams(
            max_speed_h_m_s=config.max_speed_h_m_s,
            max_speed_up_m_s=config.max_speed_v_m_s,
            max_speed_down_m_s=config.max_speed_v_m_s / 2.0,
            lag_tau_s=config.lag_tau_s,
            accel_limit_m_s2=config.accel_limit_m_s2,
            velocity_model=config.velocity_model,
        )
        self.params: dict[str, float] = {name: v for name, (_, v) in px4.DEFAULT_PARAMS.items()}
        self.params["MAV_SYS_ID"] = float(self.system_id)
        self.params["MPC_XY_VEL_MAX"] = config.max_speed_h_m_s
        self.params["MPC_Z_VEL_MAX_UP"] = config.max_speed_v_m_s
        self.params["MPC_Z_VEL_MAX_DN"] = config.max_speed_v_m_s / 2.0
        self._param_names = list(px4.DEFAULT_PARAMS)
        for name, value in config.params:
            self.params[name] = float(value)
            self._apply_param(name)
        self.events = VehicleEvents()
        self._warned: set[str] = set()
        self.geofence = Geofence()
        self._boot(start_s)
        self.state = VehicleState()
        self.time_s = start_s
        self.battery_frac = 1.0
        self._noise_ned_m: Vec3 = (0.0, 0.0, 0.0)
        self._vel_error_ne_m_s: tuple[float, float] = (0.0, 0.0)
        """Horizontal error of the velocity estimate (north, east; m/s): reported minus true."""
        self._geo_cache: tuple[float, GeodeticPoint] | None = None
        telemetry_interval_s = 1.0 / telemetry_rate_hz
        # Streams and their default intervals (s); MAV_CMD_SET_MESSAGE_INTERVAL changes them.
        self._builders: dict[int, Callable[[], Message]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mavlink2.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
        }
        self._default_intervals_s: dict[int, float] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 0.2,  # PX4 v1.17's onboard link: 5 Hz
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: telemetry_interval_s,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: telemetry_interval_s,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: telemetry_interval_s,
            mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: max(telemetry_interval_s, 0.2),
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
            mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: 2.0,
            mavlink2.MAVLINK_MSG_ID_VFR_HUD: 1.0,
        }
        self.intervals_s = dict(self._default_intervals_s)
        # Stagger the vehicles' streams so 50 vehicles do not all send in the same tick.
        phase_s = (self.system_id * 0.0137) % telemetry_interval_s
        self._next_due_s = {mid: start_s + phase_s for mid in self.intervals_s}
        self._pending: list[Message] = []
        self._reboot_pending = False
        # The stored lists live in PX4's dataman (a file): they survive a reboot, a transfer does not.
        self.missions = MissionServer(
            self.system_id,
            mavlink2.MAV_COMP_ID_AUTOPILOT1,
            send=lambda m: self._pending.append(m),
            text=self._statustext,
        )
        self._handlers: dict[str, Callable[[Message, Address, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "MISSION_COUNT": self._on_mission,
            "MISSION_ITEM_INT": self._on_mission,
            "MISSION_ITEM": self._on_mission,
            "MISSION_REQUEST_INT": self._on_mission,
            "MISSION_REQUEST": self._on_mission,
            "MISSION_REQUEST_LIST": self._on_mission,
            "MISSION_ACK": self._on_mission,
            "MISSION_CLEAR_ALL": self._on_mission,
            "REQUEST_DATA_STREAM": self._on_ignore,
            "SYSTEM_TIME": self._on_ignore,
            "RADIO_STATUS": self._on_ignore,
            "MANUAL_CONTROL": self._on_ignore,
            "RC_CHANNELS_OVERRIDE": self._on_ignore,
            "FILE_TRANSFER_PROTOCOL": self._on_ignore,
            "COMMAND_ACK": self._on_ignore,
            "PARAM_VALUE": self._on_ignore,
            "STATUSTEXT": self._on_ignore,
            "ADSB_VEHICLE": self._on_adsb_vehicle,
        }
        self._commands: dict[int, Callable[[Message, float], MavResult]] = {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink2.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink2.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink2.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink2.MAV_CMD_NAV_LOITER_UNLIM: self._cmd_loiter,
            mavlink2.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_autopilot_version,
            mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        }

    # --- state ---------------------------------------------------------------------------

    def _boot(self, now_s: float) -> None:
        self.boot_s = now_s
        self.armed = False
        self.mode: Px4Mode = px4.HOLD  # PX4 without RC boots into Hold
        self.mode_after_disarm: Px4Mode = px4.HOLD
        self.hold_ned_m: Vec3 = (0.0, 0.0, 0.0)
        self.takeoff_alt_m = 0.0
        self.rtl_alt_m = 0.0
        self.setpoint: Command | None = None
        self.sp_stream_start_s: float | None = None
        self.sp_last_s: float | None = None
        self.armed_at_s = now_s
        self.took_off_since_arming = False
        self.landed_since_s: float | None = now_s
        self.rebooting_until_s: float | None = None
        self.takeoff_cmd_s: float | None = None
        self._reset_fence_state()

    @property
    def time_boot_ms(self) -> int:
        return int((self.time_s - self.boot_s) * 1000.0) & 0xFFFFFFFF

    @property
    def silent(self) -> bool:
        """True while the vehicle must send nothing (the silent fault, or rebooting)."""
        f = self.config.faults
        if self.rebooting_until_s is not None:
            return True
        return f.silent_at_s is not None and self.time_s >= f.silent_at_s

    def link_cut(self, now_s: float) -> bool:
        f = self.config.faults
        if f.link_cut_at_s is None or now_s < f.link_cut_at_s:
            return False
        return f.link_cut_for_s is None or now_s < f.link_cut_at_s + f.link_cut_for_s

    def truth(self) -> TruthSample:
        geo = self._geodetic_now()
        s = self.state
        return TruthSample(
            time_s=self.time_s,
            system_id=self.system_id,
            lat_deg=geo.lat_deg,
            lon_deg=geo.lon_deg,
            alt_amsl_m=geo.alt_amsl_m,
            pos_ned_m=s.pos_ned_m,
            vel_ned_m_s=s.vel_ned_m_s,
            yaw_rad=s.yaw_rad,
            mode=self.mode.name,
            armed=self.armed,
            landed=s.landed,
        )

    def _geodetic_now(self) -> GeodeticPoint:
        if self._geo_cache is None or self._geo_cache[0] != self.time_s:
            self._geo_cache = (self.time_s, self.frame.to_geodetic(self.state.pos_ned_m))
        return self._geo_cache[1]

    def _set_mode(self, mode: Px4Mode, now_s: float) -> None:
        if mode in (px4.HOLD, px4.POSCTL) or (mode == px4.OFFBOARD and self.setpoint is None):
            self.hold_ned_m = self._hold_point()
        if mode == px4.RTL:
            self.rtl_alt_m = self._rtl_return_alt_m()
        if mode == px4.TAKEOFF:
            self.takeoff_cmd_s = now_s
        if mode != self.mode:
            LOG.info("vehicle %d: mode %s -> %s", self.system_id, self.mode.name, mode.name)
        self.mode = mode

    def _rtl_return_alt_m(self) -> float:
        n, e, d = self.state.pos_ned_m
        return rtl_return_alt_m(math.hypot(n, e), -d, self.params)

    def _hold_point(self) -> Vec3:
        n, e, d = self.state.pos_ned_m
        return (n, e, d)

    def _offboard_ready(self, now_s: float) -> bool:
        """PX4's rule (offboardCheck.cpp): a setpoint arrived within COM_OF_LOSS_T. One is enough."""
        if self.sp_last_s is None or self.setpoint is None:
            return False
        return now_s - self.sp_last_s <= self.params["COM_OF_LOSS_T"]

    def _statustext(self, severity: int, text: str) -> None:
        self._pending.append(mavlink2.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0))

    # --- physics -------------------------------------------------------------------------

    def _command(self) -> Command:
        """The kinematic command the current mode asks for."""
        if not self.armed:
            return Command(Behaviour.IDLE)
        mode = self.mode
        if mode == px4.TAKEOFF:
            if self.takeoff_cmd_s is not None and self.time_s - self.takeoff_cmd_s < TAKEOFF_DELAY_S:
                return (
                    Command(Behaviour.IDLE)
                    if self.state.landed
                    else Command(Behaviour.POSITION, pos_ned_m=self.hold_ned_m)
                )
            return Command(Behaviour.TAKEOFF, pos_ned_m=self.hold_ned_m, alt_m=self.takeoff_alt_m)
        if mode == px4.LAND:
            return Command(Behaviour.LAND, pos_ned_m=self.hold_ned_m)
        if mode == px4.RTL:
            return Command(Behaviour.RTL, alt_m=self.rtl_alt_m)
        if mode == px4.OFFBOARD and self.setpoint is not None:
            return self.setpoint
        if self.state.landed and self.hold_ned_m[2] >= 0.0:
            return Command(Behaviour.IDLE)  # armed on the ground in Hold: spin, do not climb
        return Command(Behaviour.POSITION, pos_ned_m=self.hold_ned_m)

    def physics(self, now_s: float, dt_s: float) -> None:
        """One fixed-rate physics tick: faults, failsafes, mode progress, kinematics."""
        self.time_s = now_s
        self._apply_timed_faults(now_s)
        self.missions.tick(now_s)
        self._check_offboard_loss(now_s)
        if self.config.faults.vel_estimate_error_m_s > 0.0:
            self.state = self._step_on_estimate(dt_s)
        else:
            self.state = step(self.state, self._command(), dt_s, self.kin)
        self._advance_mode(now_s)
        self._check_geofence(now_s)
        self._drain_battery(dt_s)

    def _step_on_estimate(self, dt_s: float) -> VehicleState:
        """One kinematic step whose velocity loop sees the estimate (truth plus the estimate's
        error), as PX4's velocity loop flies its EKF2's estimate: the true motion is the
        estimate's minus the error. On the ground the error is zero (PX4 fuses zero velocity)."""
        en, ee = self._vel_error_ne_m_s
        s = self.state
        seen = replace(s, vel_ned_m_s=(s.vel_ned_m_s[0] + en, s.vel_ned_m_s[1] + ee, s.vel_ned_m_s[2]))
        nxt = step(seen, self._command(), dt_s, self.kin)
        if nxt.landed:
            self._vel_error_ne_m_s = (0.0, 0.0)
            return nxt
        f = self.config.faults
        decay = math.exp(-dt_s / f.vel_estimate_tau_s)
        kick = f.vel_estimate_error_m_s * math.sqrt(1.0 - decay * decay)
        dn, de = self._rng.normal(0.0, kick, 2)
        self._vel_error_ne_m_s = (decay * en + float(dn), decay * ee + float(de))
        new_en, new_ee = self._vel_error_ne_m_s
        p, v = nxt.pos_ned_m, nxt.vel_ned_m_s
        return replace(
            nxt, pos_ned_m=(p[0] - en * dt_s, p[1] - ee * dt_s, p[2]), vel_ned_m_s=(v[0] - new_en, v[1] - new_ee, v[2])
        )

    def reported_vel_ned_m_s(self) -> Vec3:
        """The velocity the vehicle reports: its estimate (the truth plus the estimate's error)."""
        v = self.state.vel_ned_m_s
        en, ee = self._vel_error_ne_m_s
        return (v[0] + en, v[1] + ee, v[2])

    def _apply_timed_faults(self, now_s: float) -> None:
        f = self.config.faults
        if self.rebooting_until_s is not None and now_s >= self.rebooting_until_s:
            self.rebooting_until_s = None
            LOG.info("vehicle %d: back from reboot", self.system_id)
        if f.reboot_at_s is not None and self.events.reboots == 0 and now_s >= f.reboot_at_s:
            self._reboot(now_s)

    def _reboot(self, now_s: float) -> None:
        self.events.reboots += 1
        self._boot(now_s)
        self.missions.reset_transfer()
        self.rebooting_until_s = now_s + REBOOT_DURATION_S
        LOG.info("vehicle %d: rebooting", self.system_id)

    def _check_offboard_loss(self, now_s: float) -> None:
        # Disarmed, PX4 stays in OFFBOARD without a signal (arming is what it then refuses).
        if self.mode != px4.OFFBOARD or self.sp_last_s is None or not self.armed:
            return
        if now_s - self.sp_last_s <= self.params["COM_OF_LOSS_T"]:
            return
        self.events.offboard_failsafes += 1
        self.events.last_failsafe_s = now_s
        self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard")
        self.setpoint = None
        mode = offboard_loss_mode(int(self.params["COM_OBL_RC_ACT"]), int(self.params["NAV_RCL_ACT"]))
        if mode is None:
            self._set_mode(px4.HOLD, now_s)
            self._disarm(now_s)
            return
        self._set_mode(mode, now_s)
        if mode == px4.LAND:
            self.hold_ned_m = self._hold_point()

    def _advance_mode(self, now_s: float) -> None:
        s = self.state
        if not s.landed:
            self.landed_since_s = None
            if self.armed:
                self.took_off_since_arming = True
        elif self.landed_since_s is None:
            self.landed_since_s = now_s
        if self.mode == px4.TAKEOFF and -s.pos_ned_m[2] >= self.takeoff_alt_m - TAKEOFF_DONE_TOL_M:
            self._set_mode(px4.HOLD, now_s)
            self.hold_ned_m = (s.pos_ned_m[0], s.pos_ned_m[1], -(self.takeoff_alt_m - TAKEOFF_HOLD_SHORT_M))
        if not self.armed or self.landed_since_s is None:
            return
        landed_for_s = now_s - self.landed_since_s
        if self.took_off_since_arming and landed_for_s >= self.params["COM_DISARM_LAND"] + LAND_DETECT_DELAY_S > 0:
            self._statustext(mavlink2.MAV_SEVERITY_INFO, "Disarmed by landing")
            self._disarm(now_s)
            if self.mode in (px4.LAND, px4.RTL):
                self._set_mode(px4.HOLD, now_s)
        elif (
            not self.took_off_since_arming
            and self.mode != px4.TAKEOFF
            and now_s - self.armed_at_s >= self.params["COM_DISARM_PRFLT"] > 0
        ):
            self._statustext(mavlink2.MAV_SEVERITY_INFO, "Disarmed by auto preflight disarming")
            self._disarm(now_s)

    def _user_mode(self, mode: Px4Mode) -> None:
        """A mode a client chose (not a failsafe's). PX4 v1.17's UserModeIntention returns to the
        last such mode that neither prevents arming (Land, RTL) nor intends a takeoff when the
        vehicle disarms: AUTO.LAND > AUTO.LOITER after a landing the client started from Hold."""
        if mode not in (px4.TAKEOFF, px4.LAND, px4.RTL):
            self.mode_after_disarm = mode

    def _disarm(self, now_s: float) -> None:
        self.armed = False
        self.took_off_since_arming = False
        if self.mode in (px4.TAKEOFF, px4.LAND, px4.RTL):
            self._set_mode(self.mode_after_disarm, now_s)
        if self.mode == px4.OFFBOARD:
            self._set_mode(px4.HOLD, now_s)

    def _drain_battery(self, dt_s: float) -> None:
        if not self.armed:
            return
        rate = 1.0 if not self.state.landed else GROUND_DRAIN_FACTOR
        self.battery_frac = max(0.0, self.battery_frac - rate * dt_s / BATTERY_ENDURANCE_S)


def rtl_return_alt_m(dist_m: float, height_m: float, params: Mapping[str, float]) -> float:
    """PX4's return altitude above home (navigator/rtl.cpp, `computeReturnAltitude`, multicopter),
    fixed when RTL starts, for a vehicle `dist_m` from home horizontally at `height_m`. Within
    NAV_ACC_RAD it is 2 d; out to RTL_MIN_DIST the RTL_CONE_ANG cone's height d / tan(half
    angle), capped at RTL_RETURN_ALT and no lower than 2 NAV_ACC_RAD; farther out RTL_RETURN_ALT;
    never below the current height (a vehicle above RTL_RETURN_ALT keeps its height)."""
    max_alt_m = params["RTL_RETURN_ALT"]
    cone_deg = params["RTL_CONE_ANG"]
    if cone_deg <= 0:
        return max(max_alt_m, height_m)
    acc_rad_m = params["NAV_ACC_RAD"]
    if dist_m <= acc_rad_m:
        alt_m = 2.0 * dist_m
    else:
        alt_m = max_alt_m
        if dist_m <= params["RTL_MIN_DIST"]:
            half_angle_rad = math.radians(min(max(float(cone_deg), 1.0), 89.0))
            alt_m = min(dist_m / math.tan(half_angle_rad), alt_m)
        alt_m = max(alt_m, 2.0 * acc_rad_m)
    return max(min(alt_m, max_alt_m), height_m)


def offboard_loss_mode(ob_loss_action: int, rc_loss_action: int) -> Px4Mode | None:
    """The mode PX4 v1.17 enters when the offboard setpoints stop (None: it disarms).

    COM_OBL_RC_ACT 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm act directly; 0 Position,
    1 Altitude and 2 Stabilized need manual control, and without RC (always, here) PX4 1.17 carries
    out NAV_RCL_ACT instead (1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm; 0 Hold)
    (commander/failsafe/failsafe.cpp, checkModeFallback). Terminate is a disarm here (it falls).
    """
    direct = {px4.ObLossAction.RETURN: px4.RTL, px4.ObLossAction.LAND: px4.LAND, px4.ObLossAction.HOLD: px4.HOLD}
    if ob_loss_action in direct:
        return direct[ob_loss_action]
    if ob_loss_action in (px4.ObLossAction.TERMINATE, px4.ObLossAction.DISARM):
        return None
    by_rc = {px4.RcLossAction.HOLD: px4.HOLD, px4.RcLossAction.RETURN: px4.RTL, px4.RcLossAction.LAND: px4.LAND}
    if rc_loss_action in (px4.RcLossAction.TERMINATE, px4.RcLossAction.DISARM):
        return None
    return by_rc.get(rc_loss_action, px4.HOLD)
