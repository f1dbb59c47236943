"""`SimVehicle`'s inbound part: the dispatch of every inbound message (a table from message type
to handler; an unknown type warns once; a handler that raises is logged and the loop goes on),
the commands and their ACKs, mode requests under PX4's rules, setpoints, parameters, and the
other messages a client sends (TIMESYNC, PING, ADSB_VEHICLE, the mission protocol's to
`sitl.mission_store`)."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

from pymavlink.dialects.v20 import common as mavlink2

from sitl import px4
from sitl.geodesy import GeodeticPoint
from sitl.kinematics import Behaviour, Command, Vec3
from sitl.link import Address, Message
from sitl.px4 import MavResult, ModeFlag, Px4Mode
from sitl.vehicle_parts import SETPOINT_STREAM_MAX_GAP_S, VehicleParts

#: `SimVehicle`'s one logger, whichever part logs: `sitl.vehicle`.
LOG = logging.getLogger("sitl.vehicle")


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


class VehicleInbound(VehicleParts):
    """What `SimVehicle` does with an inbound message (a part of it: `sitl.vehicle_parts`)."""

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
        if self._fence_refuses_arming():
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
        n, e, d = self.frame.to_ned(
            GeodeticPoint(lat, lon, alt if math.isfinite(alt) else self._geodetic_now().alt_amsl_m)
        )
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
        elif frame in (
            mavlink2.MAV_FRAME_BODY_NED,
            mavlink2.MAV_FRAME_BODY_FRD,
            mavlink2.MAV_FRAME_BODY_OFFSET_NED,
            mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,
        ):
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
            name.encode("ascii"),
            px4.encode_param_value(ptype, self.params[name]),
            int(ptype),
            len(self._param_names),
            self._param_names.index(name),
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
                self.kin,
                max_speed_h_m_s=p["MPC_XY_VEL_MAX"],
                max_speed_up_m_s=p["MPC_Z_VEL_MAX_UP"],
                max_speed_down_m_s=p["MPC_Z_VEL_MAX_DN"],
                takeoff_speed_m_s=p["MPC_TKO_SPEED"],
                land_speed_m_s=p["MPC_LAND_SPEED"],
                vel_p_acc=p["MPC_XY_VEL_P_ACC"],
                vel_i_acc=p["MPC_XY_VEL_I_ACC"],
                vel_d_acc=p["MPC_XY_VEL_D_ACC"],
                z_vel_p_acc=p["MPC_Z_VEL_P_ACC"],
                z_vel_i_acc=p["MPC_Z_VEL_I_ACC"],
                tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
                acc_up_max_m_s2=p["MPC_ACC_UP_MAX"],
                acc_down_max_m_s2=p["MPC_ACC_DOWN_MAX"],
                drag_1_s=p["SIH_KDV"],
            )

    # --- misc inbound --------------------------------------------------------------------

    def _on_adsb_vehicle(self, msg: Message, addr: Address, now_s: float) -> None:
        """PX4 takes an ADSB_VEHICLE on any link as a transponder report and re-sends it on
        every link (the sender's too) under its own system id, every field kept."""
        self._pending.append(
            mavlink2.MAVLink_adsb_vehicle_message(
                msg.ICAO_address,
                msg.lat,
                msg.lon,
                msg.altitude_type,
                msg.altitude,
                msg.heading,
                msg.hor_velocity,
                msg.ver_velocity,
                msg.callsign.encode("ascii") if isinstance(msg.callsign, str) else msg.callsign,
                msg.emitter_type,
                msg.tslc,
                msg.flags,
                msg.squawk,
            )
        )

    def _on_timesync(self, msg: Message, addr: Address, now_s: float) -> None:
        if msg.tc1 == 0:
            now_ns = int(self.time_s * 1e9)
            self._pending.append(mavlink2.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_ping(self, msg: Message, addr: Address, now_s: float) -> None:
        if msg.target_system == 0:
            self._pending.append(
                mavlink2.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            )

    def _on_mission(self, msg: Message, addr: Address, now_s: float) -> None:
        """The mission protocol (FENCE, RALLY and MISSION lists): `sitl.mission_store`."""
        self.missions.handle(msg, now_s)


def _iparam(value: float, default: int = 0) -> int:
    """A COMMAND_LONG float param as an integer; NaN (MAVSDK's "unused") gives `default`."""
    return int(round(value)) if math.isfinite(value) else default


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")
