"""One simulated PX4 vehicle: modes, arming, offboard rules, commands, parameters, telemetry.

The MAVLink side of a vehicle, in PX4's conventions, around the pure kinematic model
(`sitl.kinematics.step`). The simulator's event loop calls `handle(msg, addr, now_s)` for every
inbound message, `physics(now_s, dt_s)` at the fixed physics rate and `telemetry(now_s)` after
each physics tick; the returned messages go out through the vehicle's `UdpLink`.

Inbound dispatch is a table from message type to handler; an unknown type warns once; a handler
that raises is logged and the loop goes on.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl import messages, px4
from sitl.geodesy import GeodeticPoint, LocalFrame
from sitl.kinematics import Behaviour, Command, KinematicParams, Vec3, VehicleState, step
from sitl.link import Address, Message
from sitl.manifest import VehicleConfig
from sitl.px4 import MavResult, ModeFlag, Px4Mode, SensorBit

LOG = logging.getLogger(__name__)

#: A setpoint stream counts as broken after a gap this long (s), for the events counters only:
#: PX4's offboard check is the age of the last setpoint against COM_OF_LOSS_T (offboardCheck.cpp).
SETPOINT_STREAM_MAX_GAP_S = 0.5
#: PX4's takeoff leaves the ground this long after the command (s): COM_SPOOLUP_TIME (1 s) and
#: the MPC_TKO_RAMP_T ramp (3 s) until the thrust lifts the airframe; measured 4.8-5.4 s.
TAKEOFF_DELAY_S = 4.3
#: PX4's takeoff hands over to Hold while still climbing, its trajectory ahead of the vehicle:
#: this far (m) below the altitude (fitted to Hold 6.7-7.7 s after the command, PX4 v1.17) ...
TAKEOFF_DONE_TOL_M = 0.7
#: ... and Hold settles this far (m) below it (PX4 v1.17: 2.23-2.36 m for MIS_TAKEOFF_ALT 2.5 m).
TAKEOFF_HOLD_SHORT_M = 0.2
#: PX4's land detector says landed this long after touchdown (s); disarm follows COM_DISARM_LAND later.
LAND_DETECT_DELAY_S = 0.4
#: A reboot (command or fault) keeps the vehicle silent this long (s).
REBOOT_DURATION_S = 2.0
#: Battery model: full-to-empty time armed in the air (s), 4S LiPo voltage range (V), currents (A).
BATTERY_ENDURANCE_S = 1800.0
CELL_FULL_V, CELL_EMPTY_V, N_CELLS = 4.2, 3.5, 4
HOVER_CURRENT_A, ARMED_GROUND_CURRENT_A, IDLE_CURRENT_A = 10.0, 1.0, 0.5
#: Armed on the ground the battery drains at this fraction of the in-air rate.
GROUND_DRAIN_FACTOR = 0.1
#: GPS_RAW_INT's h_acc / v_acc never claim better than this (m).
MIN_REPORTED_GPS_ACCURACY_M = 0.3


class TypeMask:
    """POSITION_TARGET_TYPEMASK bits (set = ignore that field)."""

    POSITION = (
        mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
        | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    )
    VELOCITY = (
        mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
        | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
        | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    )
    YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE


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


class SimVehicle:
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
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "REQUEST_DATA_STREAM": self._on_ignore,
            "SYSTEM_TIME": self._on_ignore,
            "MISSION_ACK": self._on_ignore,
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
            time_s=self.time_s, system_id=self.system_id, lat_deg=geo.lat_deg, lon_deg=geo.lon_deg,
            alt_amsl_m=geo.alt_amsl_m, pos_ned_m=s.pos_ned_m, vel_ned_m_s=s.vel_ned_m_s,
            yaw_rad=s.yaw_rad, mode=self.mode.name, armed=self.armed, landed=s.landed,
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
        self._pending.append(
            mavlink2.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0)
        )

    # --- physics -------------------------------------------------------------------------

    def _command(self) -> Command:
        """The kinematic command the current mode asks for."""
        if not self.armed:
            return Command(Behaviour.IDLE)
        mode = self.mode
        if mode == px4.TAKEOFF:
            if self.takeoff_cmd_s is not None and self.time_s - self.takeoff_cmd_s < TAKEOFF_DELAY_S:
                return Command(Behaviour.IDLE) if self.state.landed else Command(
                    Behaviour.POSITION, pos_ned_m=self.hold_ned_m)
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
        self._check_offboard_loss(now_s)
        if self.config.faults.vel_estimate_error_m_s > 0.0:
            self.state = self._step_on_estimate(dt_s)
        else:
            self.state = step(self.state, self._command(), dt_s, self.kin)
        self._advance_mode(now_s)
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
        return replace(nxt, pos_ned_m=(p[0] - en * dt_s, p[1] - ee * dt_s, p[2]),
                       vel_ned_m_s=(v[0] - new_en, v[1] - new_ee, v[2]))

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

    # --- inbound -------------------------------------------------------------------------

    def handle(self, msg: Message, addr: Address, now_s: float) -> None:
        """Dispatch one inbound message; never raises."""
        msg_type = msg.get_type()
        handler = self._handlers.get(msg_type)
        if handler is None:
            if msg_type not in self._warned:
                self._warned.add(msg_type)
                LOG.warning("vehicle %d: ignoring unhandled %s (warned once)", self.system_id, msg_type)
            return
        try:
            handler(msg, addr, now_s)
        except Exception:
            self.events.handler_errors += 1
            LOG.exception("vehicle %d: handler for %s failed", self.system_id, msg_type)

    def _for_me(self, msg: Message) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.system_id)

    def _on_ignore(self, msg: Message, addr: Address, now_s: float) -> None:
        return

    def _on_heartbeat(self, msg: Message, addr: Address, now_s: float) -> None:
        return  # the link already learned the sender's address

    def _on_command(self, msg: Message, addr: Address, now_s: float) -> None:
        if not self._for_me(msg):
            return
        handler = self._commands.get(msg.command)
        ack_index = len(self._pending)
        result = MavResult.UNSUPPORTED if handler is None else handler(msg, now_s)
        # The ACK goes out before whatever the command produced (a requested message, say).
        self._pending.insert(
            ack_index,
            mavlink2.MAVLink_command_ack_message(
                msg.command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    # --- commands ------------------------------------------------------------------------

    def _cmd_arm_disarm(self, msg: Message, now_s: float) -> MavResult:
        if _iparam(msg.param1) == 1:
            return self._arm(now_s)
        forced = _iparam(msg.param2) == px4.FORCE_DISARM_MAGIC
        if not self.armed:
            return MavResult.ACCEPTED
        if not self.state.landed and not forced:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MavResult.DENIED
        self._disarm(now_s)
        return MavResult.ACCEPTED

    def _arm(self, now_s: float) -> MavResult:
        if self.armed:
            return MavResult.ACCEPTED
        if self.config.faults.refuse_arm:
            self.events.arm_denied += 1
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Preflight Fail: simulated fault")
            return MavResult.DENIED
        if self.mode == px4.OFFBOARD and not self._offboard_ready(now_s):
            self.events.arm_denied += 1
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard signal")
            return MavResult.TEMPORARILY_REJECTED  # as PX4 v1.17 answers
        if self.mode in (px4.LAND, px4.RTL):
            self.events.arm_denied += 1
            return MavResult.DENIED
        self.armed = True
        self.armed_at_s = now_s
        self.took_off_since_arming = False
        self.hold_ned_m = self._hold_point()
        return MavResult.ACCEPTED

    def _cmd_takeoff(self, msg: Message, now_s: float) -> MavResult:
        if not self.armed:
            return MavResult.ACCEPTED  # as PX4 v1.17: acknowledged; a disarmed vehicle stays down
        default_alt_m = self.params["MIS_TAKEOFF_ALT"]
        alt_amsl_m = msg.param7 if hasattr(msg, "param7") else msg.z
        alt_m = default_alt_m
        if math.isfinite(alt_amsl_m):
            # PX4 reads param7 as AMSL; a target below home + 1 m falls back to MIS_TAKEOFF_ALT.
            requested = alt_amsl_m - self.home.alt_amsl_m
            if requested >= 1.0:
                alt_m = requested
            else:
                self._statustext(mavlink2.MAV_SEVERITY_WARNING, "Takeoff altitude below home: using MIS_TAKEOFF_ALT")
        self.takeoff_alt_m = max(alt_m, -self.state.pos_ned_m[2])
        self.hold_ned_m = self._hold_point()
        self._set_mode(px4.TAKEOFF, now_s)
        return MavResult.ACCEPTED

    def _cmd_land(self, msg: Message, now_s: float) -> MavResult:
        if not self.armed:
            return MavResult.ACCEPTED  # as PX4 v1.17: acknowledged, nothing to land
        self.hold_ned_m = self._hold_point()
        self._set_mode(px4.LAND, now_s)
        return MavResult.ACCEPTED

    def _cmd_rtl(self, msg: Message, now_s: float) -> MavResult:
        if not self.armed:
            return MavResult.ACCEPTED  # as PX4 v1.17: acknowledged, nothing to fly
        self._set_mode(px4.RTL, now_s)
        return MavResult.ACCEPTED

    def _cmd_loiter(self, msg: Message, now_s: float) -> MavResult:
        self._set_mode(px4.HOLD, now_s)
        self._user_mode(px4.HOLD)
        return MavResult.ACCEPTED

    def _cmd_reposition(self, msg: Message, now_s: float) -> MavResult:
        if not self.armed or self.state.landed:
            return MavResult.DENIED
        lat, lon, alt = self._command_location(msg)
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return MavResult.DENIED
        n, e, d = self.frame.to_ned(GeodeticPoint(lat, lon, alt if math.isfinite(alt) else self._geodetic_now().alt_amsl_m))
        self._set_mode(px4.HOLD, now_s)
        self._user_mode(px4.HOLD)
        self.hold_ned_m = (n, e, min(d, 0.0))
        return MavResult.ACCEPTED

    @staticmethod
    def _command_location(msg: Message) -> tuple[float, float, float]:
        if msg.get_type() == "COMMAND_INT":
            return msg.x / 1e7, msg.y / 1e7, msg.z
        return msg.param5, msg.param6, msg.param7

    def _cmd_set_mode(self, msg: Message, now_s: float) -> MavResult:
        if not _iparam(msg.param1) & ModeFlag.CUSTOM_MODE_ENABLED:
            return MavResult.UNSUPPORTED
        try:
            main = px4.MainMode(_iparam(msg.param2))
            sub = px4.AutoSubMode(_iparam(msg.param3)) if main == px4.MainMode.AUTO else px4.AutoSubMode.NONE
        except ValueError:
            return MavResult.ACCEPTED  # PX4 v1.17 acknowledges a main mode it does not have, and ignores it
        return self.request_mode(Px4Mode(main, sub), now_s)

    def modes_refused(self, now_s: float) -> bool:
        """True once the `refuse_modes_after_s` fault is on: every mode command is DENIED."""
        after_s = self.config.faults.refuse_modes_after_s
        return after_s is not None and now_s >= after_s

    def request_mode(self, mode: Px4Mode, now_s: float) -> MavResult:
        """A mode switch under PX4's rules; returns the COMMAND_ACK result."""
        if mode not in px4.SUPPORTED_MODES:
            return MavResult.UNSUPPORTED
        if self.modes_refused(now_s):
            # Checked before "already in that mode": the fault refuses every mode command.
            self.events.modes_refused += 1
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"Switching to {mode.name} denied: simulated fault")
            return MavResult.DENIED
        if mode == self.mode:
            self._user_mode(mode)
            return MavResult.ACCEPTED
        if mode == px4.OFFBOARD and self.armed and not self._offboard_ready(now_s):
            # PX4 v1.17 acknowledges it but stays where it is (disarmed it switches: PX4 allows
            # every mode change while disarmed and refuses the arming instead).
            self.events.offboard_denied += 1
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return MavResult.ACCEPTED
        if mode in (px4.TAKEOFF, px4.LAND, px4.RTL) and not self.armed:
            return MavResult.ACCEPTED  # PX4 answers ACCEPTED; nothing flies disarmed
        if mode == px4.TAKEOFF:
            self.takeoff_alt_m = max(self.params["MIS_TAKEOFF_ALT"], -self.state.pos_ned_m[2])
            self.hold_ned_m = self._hold_point()
        if mode == px4.LAND:
            self.hold_ned_m = self._hold_point()
        self._set_mode(mode, now_s)
        self._user_mode(mode)
        return MavResult.ACCEPTED

    def _on_set_mode(self, msg: Message, addr: Address, now_s: float) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        if not msg.base_mode & ModeFlag.CUSTOM_MODE_ENABLED:
            return
        try:
            self.request_mode(Px4Mode.from_custom_mode(msg.custom_mode), now_s)
        except ValueError:
            LOG.warning("vehicle %d: SET_MODE with unknown custom_mode %#x", self.system_id, msg.custom_mode)

    def _cmd_set_message_interval(self, msg: Message, now_s: float) -> MavResult:
        msg_id = _iparam(msg.param1)
        interval_us = msg.param2 if math.isfinite(msg.param2) else 0.0
        if msg_id not in self._builders or msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return MavResult.FAILED  # PX4 v1.17's answer to an unknown id and to HEARTBEAT
        if interval_us < 0:
            self.intervals_s.pop(msg_id, None)  # -1: stop the stream
        elif interval_us == 0:
            default = self._default_intervals_s.get(msg_id)
            if default is None:
                self.intervals_s.pop(msg_id, None)
            else:
                self.intervals_s[msg_id] = default
        else:
            self.intervals_s[msg_id] = interval_us / 1e6
        self._next_due_s[msg_id] = now_s
        return MavResult.ACCEPTED

    def _cmd_get_message_interval(self, msg: Message, now_s: float) -> MavResult:
        msg_id = _iparam(msg.param1)
        interval = self.intervals_s.get(msg_id)
        interval_us = -1 if interval is None else int(interval * 1e6)
        self._pending.append(mavlink2.MAVLink_message_interval_message(msg_id, interval_us))
        return MavResult.ACCEPTED

    def _cmd_request_message(self, msg: Message, now_s: float) -> MavResult:
        builder = self._builders.get(_iparam(msg.param1))
        if builder is None:
            return MavResult.UNSUPPORTED
        self._pending.append(builder())
        return MavResult.ACCEPTED

    def _cmd_request_autopilot_version(self, msg: Message, now_s: float) -> MavResult:
        self._pending.append(self._autopilot_version())
        return MavResult.ACCEPTED

    def _cmd_reboot(self, msg: Message, now_s: float) -> MavResult:
        if _iparam(msg.param1) != 1:
            return MavResult.UNSUPPORTED
        if self.armed:
            return MavResult.DENIED
        self._reboot_pending = True  # after the ACK has gone out (see telemetry())
        return MavResult.ACCEPTED

    # --- setpoints -----------------------------------------------------------------------

    def _note_setpoint(self, now_s: float) -> None:
        self.events.setpoints += 1
        if self.sp_last_s is None or now_s - self.sp_last_s > SETPOINT_STREAM_MAX_GAP_S:
            self.sp_stream_start_s = now_s
        self.sp_last_s = now_s

    def _on_setpoint_local(self, msg: Message, addr: Address, now_s: float) -> None:
        if not self._for_me(msg):
            return
        frame = msg.coordinate_frame
        yaw = self.state.yaw_rad
        cos_y, sin_y = math.cos(yaw), math.sin(yaw)
        pos_used = not msg.type_mask & TypeMask.POSITION
        vel_used = not msg.type_mask & TypeMask.VELOCITY
        x, y, z = msg.x, msg.y, msg.z
        vx, vy, vz = msg.vx, msg.vy, msg.vz
        if frame == mavlink2.MAV_FRAME_LOCAL_NED:
            pos = (x, y, z)
            vel = (vx, vy, vz)
        elif frame in (mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_FRD,
                       mavlink2.MAV_FRAME_BODY_OFFSET_NED, mavlink2.MAV_FRAME_LOCAL_OFFSET_NED):
            body = frame != mavlink2.MAV_FRAME_LOCAL_OFFSET_NED
            if body:
                x, y = cos_y * x - sin_y * y, sin_y * x + cos_y * y
                vx, vy = cos_y * vx - sin_y * vy, sin_y * vx + cos_y * vy
            here = self.state.pos_ned_m
            pos = (here[0] + x, here[1] + y, here[2] + z)
            vel = (vx, vy, vz)
        else:
            self._ignore_setpoint(f"frame {frame}")
            return
        self._accept_setpoint(msg, pos if pos_used else None, vel if vel_used else None, now_s)

    def _on_setpoint_global(self, msg: Message, addr: Address, now_s: float) -> None:
        if not self._for_me(msg):
            return
        pos_used = not msg.type_mask & TypeMask.POSITION
        vel = (msg.vx, msg.vy, msg.vz)
        pos = None
        if pos_used:
            if msg.coordinate_frame == mavlink2.MAV_FRAME_GLOBAL_INT:
                alt = msg.alt
            elif msg.coordinate_frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                alt = msg.alt + self.home.alt_amsl_m
            else:
                self._ignore_setpoint(f"frame {msg.coordinate_frame}")
                return
            pos = self.frame.to_ned(GeodeticPoint(msg.lat_int / 1e7, msg.lon_int / 1e7, alt))
        vel_used = not msg.type_mask & TypeMask.VELOCITY
        self._accept_setpoint(msg, pos, vel if vel_used else None, now_s)

    def _ignore_setpoint(self, why: str) -> None:
        self.events.setpoints_ignored += 1
        if why not in self._warned:
            self._warned.add(why)
            LOG.warning("vehicle %d: setpoint ignored: %s (warned once)", self.system_id, why)

    def _accept_setpoint(self, msg: Message, pos: Vec3 | None, vel: Vec3 | None, now_s: float) -> None:
        yaw = None if msg.type_mask & TypeMask.YAW else msg.yaw
        if yaw is not None and not math.isfinite(yaw):
            yaw = None
        if pos is not None and all(math.isfinite(c) for c in pos):
            ff = vel if vel is not None and all(math.isfinite(c) for c in vel) else (0.0, 0.0, 0.0)
            self.setpoint = Command(Behaviour.POSITION, pos_ned_m=pos, vel_ned_m_s=ff, yaw_rad=yaw)
        elif vel is not None and all(math.isfinite(c) for c in vel):
            self.setpoint = Command(Behaviour.VELOCITY, vel_ned_m_s=vel, yaw_rad=yaw)
        else:
            self._ignore_setpoint("no usable position or velocity (accelerations are not flown)")
            return
        self._note_setpoint(now_s)

    # --- parameters ----------------------------------------------------------------------

    def _param_value(self, name: str) -> Message:
        ptype, _ = px4.DEFAULT_PARAMS[name]
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"), px4.encode_param_value(ptype, self.params[name]), int(ptype),
            len(self._param_names), self._param_names.index(name),
        )

    def _on_param_request_list(self, msg: Message, addr: Address, now_s: float) -> None:
        if self._for_me(msg):
            self._pending.extend(self._param_value(n) for n in self._param_names)

    def _on_param_request_read(self, msg: Message, addr: Address, now_s: float) -> None:
        if not self._for_me(msg):
            return
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._pending.append(self._param_value(self._param_names[msg.param_index]))
            return
        if name in self.params:
            self._pending.append(self._param_value(name))
        # PX4 stays silent on an unknown name; the client times out.

    def _on_param_set(self, msg: Message, addr: Address, now_s: float) -> None:
        if not self._for_me(msg):
            return
        name = _param_name(msg.param_id)
        if name not in self.params:
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"Unknown param {name}")
            return
        ptype, _ = px4.DEFAULT_PARAMS[name]
        old = self.params[name]
        self.params[name] = px4.decode_param_value(ptype, msg.param_value)
        try:
            self._apply_param(name)
        except ValueError as exc:
            self.params[name] = old  # PX4 answers with the unchanged value
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"{name}: {exc}"[:50])
        self._pending.append(self._param_value(name))

    def _apply_param(self, name: str) -> None:
        p = self.params
        if name.startswith("MPC_") or name == "SIH_KDV":
            self.kin = replace(
                self.kin, max_speed_h_m_s=p["MPC_XY_VEL_MAX"], max_speed_up_m_s=p["MPC_Z_VEL_MAX_UP"],
                max_speed_down_m_s=p["MPC_Z_VEL_MAX_DN"], takeoff_speed_m_s=p["MPC_TKO_SPEED"],
                land_speed_m_s=p["MPC_LAND_SPEED"], vel_p_acc=p["MPC_XY_VEL_P_ACC"], vel_i_acc=p["MPC_XY_VEL_I_ACC"],
                vel_d_acc=p["MPC_XY_VEL_D_ACC"], z_vel_p_acc=p["MPC_Z_VEL_P_ACC"], z_vel_i_acc=p["MPC_Z_VEL_I_ACC"],
                tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]), acc_up_max_m_s2=p["MPC_ACC_UP_MAX"],
                acc_down_max_m_s2=p["MPC_ACC_DOWN_MAX"], drag_1_s=p["SIH_KDV"],
            )

    # --- misc inbound --------------------------------------------------------------------

    def _on_adsb_vehicle(self, msg: Message, addr: Address, now_s: float) -> None:
        """PX4 takes an ADSB_VEHICLE on any link as a transponder report and re-sends it on
        every link (the sender's too) under its own system id, every field kept."""
        self._pending.append(mavlink2.MAVLink_adsb_vehicle_message(
            msg.ICAO_address, msg.lat, msg.lon, msg.altitude_type, msg.altitude, msg.heading, msg.hor_velocity,
            msg.ver_velocity, msg.callsign.encode("ascii") if isinstance(msg.callsign, str) else msg.callsign,
            msg.emitter_type, msg.tslc, msg.flags, msg.squawk))

    def _on_timesync(self, msg: Message, addr: Address, now_s: float) -> None:
        if msg.tc1 == 0:
            now_ns = int(self.time_s * 1e9)
            self._pending.append(mavlink2.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_ping(self, msg: Message, addr: Address, now_s: float) -> None:
        if msg.target_system == 0:
            self._pending.append(
                mavlink2.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            )

    def _on_mission_request_list(self, msg: Message, addr: Address, now_s: float) -> None:
        if self._for_me(msg):
            # No missions in this simulator: an honest empty list.
            self._pending.append(
                mavlink2.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                )
            )

    # --- telemetry -----------------------------------------------------------------------

    def telemetry(self, now_s: float) -> list[Message]:
        """Replies queued by handlers plus every stream that is due at `now_s`."""
        out = self._pending
        self._pending = []
        position_due = False
        for msg_id, interval_s in self.intervals_s.items():
            due = self._next_due_s.get(msg_id, now_s)
            if now_s + 1e-9 >= due:
                if msg_id in (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                              mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                              mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT) and not position_due:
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
        return messages.sys_status(self._health_bits(), voltage_v=self._battery_voltage_v(),
                                   current_a=self._current_a(), remaining_frac=self.battery_frac)

    def _extended_sys_state(self) -> Message:
        return messages.extended_sys_state(self._landed_state())

    def _attitude(self) -> Message:
        return messages.attitude(self.time_boot_ms, yaw_rad=self.state.yaw_rad,
                                 accel_ned_m_s2=self.state.accel_ned_m_s2)

    def _local_position_ned(self) -> Message:
        return messages.local_position_ned(self.time_boot_ms, pos_ned_m=self._reported_ned(),
                                           vel_ned_m_s=self.reported_vel_ned_m_s())

    def _global_position_int(self) -> Message:
        return messages.global_position_int(
            self.time_boot_ms, point=self._reported_geo(), home_alt_amsl_m=self.home.alt_amsl_m,
            vel_ned_m_s=self.reported_vel_ned_m_s(), yaw_rad=self.state.yaw_rad,
        )

    def _gps_raw_int(self) -> Message:
        return messages.gps_raw_int(
            int(self.time_s * 1e6), point=self._reported_geo(), vel_ned_m_s=self.state.vel_ned_m_s,
            accuracy_m=max(self.config.faults.pos_noise_m, MIN_REPORTED_GPS_ACCURACY_M),
        )

    def _home_position(self) -> Message:
        return messages.home_position(self.home, time_usec=int(self.time_s * 1e6))

    def _battery_status(self) -> Message:
        return messages.battery_status(
            voltage_v=self._battery_voltage_v(), current_a=self._current_a(),
            remaining_frac=self.battery_frac, capacity_mah=self.params["BAT1_CAPACITY"],
            endurance_s=BATTERY_ENDURANCE_S,
        )

    def _autopilot_version(self) -> Message:
        return messages.autopilot_version(self.system_id)

    def _system_time(self) -> Message:
        return messages.system_time(self.time_boot_ms)

    def _vfr_hud(self) -> Message:
        return messages.vfr_hud(vel_ned_m_s=self.reported_vel_ned_m_s(), yaw_rad=self.state.yaw_rad,
                                alt_amsl_m=self._geodetic_now().alt_amsl_m, armed=self.armed)


def _iparam(value: float, default: int = 0) -> int:
    """A COMMAND_LONG float param as an integer; NaN (MAVSDK's "unused") gives `default`."""
    return int(round(value)) if math.isfinite(value) else default


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")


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
