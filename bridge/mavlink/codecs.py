"""Pure MAVLink codecs: planner commands -> message fields, received messages -> typed telemetry.

Nothing here opens a socket or keeps state: every function maps values to values, so the
wire conventions (MAVLink's integer scalings, NED, type_mask bits) are tested byte for byte
without a link. `bridge.mavlink.link` is the one module that sends and receives.

Frames: the planner works in mission ENU (x east, y north); PX4's setpoints are in the
vehicle's own local NED frame (x north, y east, z down). Wire integers keep their scaling in
the names they arrive with (`lat_e7`, `alt_mm`) and are converted through the named constants
below, never with a bare `/ 1e7`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Any

import numpy as np

# --- wire scalings -------------------------------------------------------------------------
#: GLOBAL_POSITION_INT / GPS_RAW_INT / HOME_POSITION / ADSB_VEHICLE latitude and longitude.
DEG_PER_E7 = 1e-7
#: GLOBAL_POSITION_INT altitudes and ADSB_VEHICLE altitude are in millimetres.
M_PER_MM = 1e-3
#: GLOBAL_POSITION_INT velocities and ADSB_VEHICLE speeds are in cm/s.
M_S_PER_CM_S = 1e-2
#: GLOBAL_POSITION_INT hdg and ADSB_VEHICLE heading are in centidegrees.
DEG_PER_CDEG = 1e-2
#: GLOBAL_POSITION_INT hdg when the heading is unknown.
HEADING_UNKNOWN_CDEG = 65535
MS_PER_S = 1000.0
US_PER_S = 1_000_000.0


# --- MAVLink constants we use (values of common.xml) -------------------------------------
class MavFrame(IntEnum):
    """MAV_FRAME (the subset the bridge sends)."""

    GLOBAL = 0
    LOCAL_NED = 1


class PositionTargetTypemask(IntFlag):
    """POSITION_TARGET_TYPEMASK: a set bit means "ignore this field"."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


#: Velocity-only setpoint: position, acceleration, yaw and yaw rate ignored (0x0DC7 = 3527).
#: With yaw and yaw rate both ignored PX4 keeps the current heading.
VELOCITY_ONLY_TYPE_MASK = (
    PositionTargetTypemask.X_IGNORE
    | PositionTargetTypemask.Y_IGNORE
    | PositionTargetTypemask.Z_IGNORE
    | PositionTargetTypemask.AX_IGNORE
    | PositionTargetTypemask.AY_IGNORE
    | PositionTargetTypemask.AZ_IGNORE
    | PositionTargetTypemask.YAW_IGNORE
    | PositionTargetTypemask.YAW_RATE_IGNORE
)


class MavCmd(IntEnum):
    """MAV_CMD (the subset the bridge sends)."""

    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    RUN_PREARM_CHECKS = 401
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class MavAutopilot(IntEnum):
    """MAV_AUTOPILOT of a HEARTBEAT (the ones we name)."""

    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavType(IntEnum):
    """MAV_TYPE (the ones we name)."""

    GENERIC = 0
    QUADROTOR = 2
    GCS = 6
    ONBOARD_CONTROLLER = 18
    ADSB = 27


class MavModeFlag(IntFlag):
    """MAV_MODE_FLAG bits of HEARTBEAT.base_mode."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class MavLandedState(IntEnum):
    """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class GpsFixType(IntEnum):
    """GPS_FIX_TYPE of GPS_RAW_INT."""

    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3
    DGPS = 4
    RTK_FLOAT = 5
    RTK_FIXED = 6


class SysStatusSensor(IntFlag):
    """MAV_SYS_STATUS_SENSOR bits the preflight check looks at."""

    GYRO_3D = 1
    ACCEL_3D = 2
    MAG_3D = 4
    ABSOLUTE_PRESSURE = 8
    GPS = 32
    PREARM_CHECK = 0x10000000
    """The autopilot's own pre-arm checks pass (PX4 reports it in SYS_STATUS)."""


#: Sensors that must be healthy (when present) before arming.
PREFLIGHT_SENSORS = (
    SysStatusSensor.GYRO_3D
    | SysStatusSensor.ACCEL_3D
    | SysStatusSensor.ABSOLUTE_PRESSURE
    | SysStatusSensor.GPS
    | SysStatusSensor.PREARM_CHECK
)


class AdsbFlags(IntFlag):
    """ADSB_FLAGS of ADSB_VEHICLE."""

    VALID_COORDS = 1
    VALID_ALTITUDE = 2
    VALID_HEADING = 4
    VALID_VELOCITY = 8
    VALID_CALLSIGN = 16
    VALID_SQUAWK = 32
    SIMULATED = 64
    VERTICAL_VELOCITY_VALID = 128


class MessageId(IntEnum):
    """Message ids the bridge asks rates for or requests once."""

    HEARTBEAT = 0
    SYS_STATUS = 1
    GPS_RAW_INT = 24
    ATTITUDE = 30
    LOCAL_POSITION_NED = 32
    GLOBAL_POSITION_INT = 33
    BATTERY_STATUS = 147
    AUTOPILOT_VERSION = 148
    HOME_POSITION = 242
    EXTENDED_SYS_STATE = 245
    ADSB_VEHICLE = 246


# --- outbound: field sets for the link to send ----------------------------------------------
@dataclass(frozen=True)
class CommandLong:
    """The fields of a COMMAND_LONG, without the target (the link fills it in)."""

    command: MavCmd
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7, in the command's own units."""

    @staticmethod
    def of(command: MavCmd, *params: float) -> CommandLong:
        """Build from up to seven params; the rest are 0."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return CommandLong(command=command, params=(p[0], p[1], p[2], p[3], p[4], p[5], p[6]))


@dataclass(frozen=True)
class PositionTargetLocalNed:
    """The fields of a SET_POSITION_TARGET_LOCAL_NED, in the order pymavlink's `_send` takes them."""

    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    x: float
    y: float
    z: float
    vx: float
    """North velocity in the vehicle's local NED frame, m/s."""
    vy: float
    """East velocity, m/s."""
    vz: float
    """Down velocity, m/s."""
    afx: float = 0.0
    afy: float = 0.0
    afz: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0

    def as_args(self) -> tuple[Any, ...]:
        """Positional arguments for pymavlink's `set_position_target_local_ned_send`."""
        return (
            self.time_boot_ms,
            self.target_system,
            self.target_component,
            self.coordinate_frame,
            self.type_mask,
            self.x,
            self.y,
            self.z,
            self.vx,
            self.vy,
            self.vz,
            self.afx,
            self.afy,
            self.afz,
            self.yaw,
            self.yaw_rate,
        )


def altitude_hold_vz_ned_m_s(alt_m: float, target_alt_m: float, *, gain_per_s: float, max_speed_m_s: float) -> float:
    """Vertical velocity (NED, positive down) that brings `alt_m` to `target_alt_m`.

    A proportional correction, saturated at `max_speed_m_s`. Both altitudes must share a
    datum (e.g. AMSL). We hold altitude this way, rather than with a position-z component,
    so every setpoint stays velocity-only (one type_mask for all phases).
    """
    if gain_per_s <= 0 or max_speed_m_s <= 0:
        raise ValueError("gain_per_s and max_speed_m_s must be positive")
    climb_m_s = gain_per_s * (target_alt_m - alt_m)
    climb_m_s = max(-max_speed_m_s, min(max_speed_m_s, climb_m_s))
    return -climb_m_s


def velocity_setpoint(
    vel_ned_m_s: np.ndarray,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> PositionTargetLocalNed:
    """A velocity-only SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED.

    `vel_ned_m_s` is (3,) north, east, down in the vehicle's local NED frame.
    """
    vel = np.asarray(vel_ned_m_s, dtype=float)
    if vel.shape != (3,) or not np.all(np.isfinite(vel)):
        raise ValueError(f"vel_ned_m_s must be 3 finite numbers, got {vel_ned_m_s!r}")
    return PositionTargetLocalNed(
        time_boot_ms=int(time_boot_ms) & 0xFFFFFFFF,
        target_system=int(target_system),
        target_component=int(target_component),
        coordinate_frame=int(MavFrame.LOCAL_NED),
        type_mask=int(VELOCITY_ONLY_TYPE_MASK),
        x=0.0,
        y=0.0,
        z=0.0,
        vx=float(vel[0]),
        vy=float(vel[1]),
        vz=float(vel[2]),
    )


def set_message_interval(message_id: int, rate_hz: float) -> CommandLong:
    """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval in microseconds."""
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    return CommandLong.of(MavCmd.SET_MESSAGE_INTERVAL, float(message_id), US_PER_S / rate_hz)


def stop_message(message_id: int) -> CommandLong:
    """MAV_CMD_SET_MESSAGE_INTERVAL with interval -1: stop streaming `message_id` on this link."""
    return CommandLong.of(MavCmd.SET_MESSAGE_INTERVAL, float(message_id), -1.0)


def request_message(message_id: int) -> CommandLong:
    """MAV_CMD_REQUEST_MESSAGE: param1 message id (sent once)."""
    return CommandLong.of(MavCmd.REQUEST_MESSAGE, float(message_id))


# --- inbound: typed telemetry --------------------------------------------------------------
@dataclass(frozen=True)
class Heartbeat:
    """A HEARTBEAT from a vehicle."""

    system_id: int
    component_id: int
    autopilot: int
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        """True when MAV_MODE_FLAG_SAFETY_ARMED is set."""
        return bool(self.base_mode & MavModeFlag.SAFETY_ARMED)


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT, scaled to SI."""

    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    """Altitude above mean sea level (PX4 reports AMSL here)."""
    relative_alt_m: float
    """Altitude above home."""
    vel_ned_m_s: tuple[float, float, float]
    """Ground velocity, north, east, down."""
    heading_deg: float | None
    """Heading, degrees clockwise from north, or None when unknown."""


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: position and velocity in the vehicle's own local NED frame (origin: its home)."""

    time_boot_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: the geodetic home and where it lies in the local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: tuple[float, float, float]
    """The home's position in the vehicle's local NED frame (PX4: usually near zero)."""


@dataclass(frozen=True)
class GpsRaw:
    """GPS_RAW_INT: fix quality."""

    fix_type: GpsFixType
    satellites_visible: int

    @property
    def has_3d_fix(self) -> bool:
        """A 3-D fix or better."""
        return self.fix_type >= GpsFixType.FIX_3D


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS: sensor bits and battery."""

    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    battery_remaining_pct: int
    """-1 when unknown."""

    def unhealthy_sensors(self, required: int = int(PREFLIGHT_SENSORS)) -> list[str]:
        """Names of required sensors that are present but not healthy."""
        bad = required & self.sensors_present & ~self.sensors_health
        return [s.name or str(int(s)) for s in SysStatusSensor if bad & s]


@dataclass(frozen=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE: the landed state."""

    landed_state: MavLandedState


@dataclass(frozen=True)
class CommandAck:
    """COMMAND_ACK: the result of one command."""

    command: int
    result: int

    @property
    def result_name(self) -> str:
        """MAV_RESULT name, or the number when unknown."""
        try:
            return MavResult(self.result).name
        except ValueError:
            return str(self.result)


@dataclass(frozen=True)
class TrafficReport:
    """ADSB_VEHICLE: one traffic report relayed by a vehicle's receiver."""

    icao_address: int
    callsign: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    """Altitude in metres; geometric (AMSL) or pressure (QNH), as `altitude_type` says."""
    altitude_type: int
    heading_deg: float
    """Course over ground, degrees clockwise from north."""
    hor_speed_m_s: float
    ver_speed_up_m_s: float
    """Vertical speed, positive up (ADSB_VEHICLE's convention)."""
    tslc_s: int
    """Time since the receiver last heard this vehicle."""
    flags: int

    @property
    def has_position(self) -> bool:
        """ADSB_FLAGS_VALID_COORDS set."""
        return bool(self.flags & AdsbFlags.VALID_COORDS)

    @property
    def vel_ne_m_s(self) -> tuple[float, float]:
        """Horizontal velocity (north, east); zero when the velocity or heading is flagged invalid."""
        if not (self.flags & AdsbFlags.VALID_VELOCITY and self.flags & AdsbFlags.VALID_HEADING):
            return (0.0, 0.0)
        heading_rad = math.radians(self.heading_deg)
        return (self.hor_speed_m_s * math.cos(heading_rad), self.hor_speed_m_s * math.sin(heading_rad))


def decode_heartbeat(msg: Any) -> Heartbeat:
    """HEARTBEAT -> Heartbeat (the sender's ids from the MAVLink header)."""
    return Heartbeat(
        system_id=int(msg.get_srcSystem()),
        component_id=int(msg.get_srcComponent()),
        autopilot=int(msg.autopilot),
        vehicle_type=int(msg.type),
        base_mode=int(msg.base_mode),
        custom_mode=int(msg.custom_mode),
        system_status=int(msg.system_status),
    )


def decode_global_position(msg: Any) -> GlobalPosition:
    """GLOBAL_POSITION_INT -> GlobalPosition."""
    hdg = None if int(msg.hdg) == HEADING_UNKNOWN_CDEG else int(msg.hdg) * DEG_PER_CDEG
    return GlobalPosition(
        time_boot_s=int(msg.time_boot_ms) / MS_PER_S,
        lat_deg=int(msg.lat) * DEG_PER_E7,
        lon_deg=int(msg.lon) * DEG_PER_E7,
        alt_amsl_m=int(msg.alt) * M_PER_MM,
        relative_alt_m=int(msg.relative_alt) * M_PER_MM,
        vel_ned_m_s=(int(msg.vx) * M_S_PER_CM_S, int(msg.vy) * M_S_PER_CM_S, int(msg.vz) * M_S_PER_CM_S),
        heading_deg=hdg,
    )


def decode_local_position(msg: Any) -> LocalPosition:
    """LOCAL_POSITION_NED -> LocalPosition (already metres and m/s on the wire)."""
    return LocalPosition(
        time_boot_s=int(msg.time_boot_ms) / MS_PER_S,
        pos_ned_m=(float(msg.x), float(msg.y), float(msg.z)),
        vel_ned_m_s=(float(msg.vx), float(msg.vy), float(msg.vz)),
    )


def decode_home_position(msg: Any) -> HomePosition:
    """HOME_POSITION -> HomePosition."""
    return HomePosition(
        lat_deg=int(msg.latitude) * DEG_PER_E7,
        lon_deg=int(msg.longitude) * DEG_PER_E7,
        alt_amsl_m=int(msg.altitude) * M_PER_MM,
        pos_ned_m=(float(msg.x), float(msg.y), float(msg.z)),
    )


def decode_gps_raw(msg: Any) -> GpsRaw:
    """GPS_RAW_INT -> GpsRaw (unknown fix types count as no fix)."""
    try:
        fix = GpsFixType(int(msg.fix_type))
    except ValueError:
        fix = GpsFixType.NO_FIX
    return GpsRaw(fix_type=fix, satellites_visible=int(msg.satellites_visible))


def decode_sys_status(msg: Any) -> SysStatus:
    """SYS_STATUS -> SysStatus."""
    return SysStatus(
        sensors_present=int(msg.onboard_control_sensors_present),
        sensors_enabled=int(msg.onboard_control_sensors_enabled),
        sensors_health=int(msg.onboard_control_sensors_health),
        battery_remaining_pct=int(msg.battery_remaining),
    )


def decode_extended_sys_state(msg: Any) -> ExtendedSysState:
    """EXTENDED_SYS_STATE -> ExtendedSysState."""
    try:
        landed = MavLandedState(int(msg.landed_state))
    except ValueError:
        landed = MavLandedState.UNDEFINED
    return ExtendedSysState(landed_state=landed)


class MavProtocolCapability(IntFlag):
    """MAV_PROTOCOL_CAPABILITY bits of AUTOPILOT_VERSION the bridge looks at."""

    MISSION_INT = 4
    MISSION_FENCE = 1 << 16
    MISSION_RALLY = 1 << 17


@dataclass(frozen=True)
class AutopilotVersion:
    """AUTOPILOT_VERSION: what the autopilot says it can do."""

    capabilities: int
    """MAV_PROTOCOL_CAPABILITY bits (`MavProtocolCapability`)."""
    flight_sw_version: int

    def declares(self, capability: MavProtocolCapability) -> bool:
        """Whether every bit of `capability` is set."""
        return (self.capabilities & int(capability)) == int(capability)


def decode_autopilot_version(msg: Any) -> AutopilotVersion:
    """AUTOPILOT_VERSION -> AutopilotVersion."""
    return AutopilotVersion(capabilities=int(msg.capabilities), flight_sw_version=int(msg.flight_sw_version))


def decode_command_ack(msg: Any) -> CommandAck:
    """COMMAND_ACK -> CommandAck."""
    return CommandAck(command=int(msg.command), result=int(msg.result))


def decode_traffic_report(msg: Any) -> TrafficReport:
    """ADSB_VEHICLE -> TrafficReport."""
    callsign = msg.callsign
    if isinstance(callsign, bytes):
        callsign = callsign.decode("ascii", errors="replace")
    return TrafficReport(
        icao_address=int(msg.ICAO_address),
        callsign=str(callsign).rstrip("\x00 ").strip(),
        lat_deg=int(msg.lat) * DEG_PER_E7,
        lon_deg=int(msg.lon) * DEG_PER_E7,
        alt_m=int(msg.altitude) * M_PER_MM,
        altitude_type=int(msg.altitude_type),
        heading_deg=int(msg.heading) * DEG_PER_CDEG,
        hor_speed_m_s=int(msg.hor_velocity) * M_S_PER_CM_S,
        ver_speed_up_m_s=int(msg.ver_velocity) * M_S_PER_CM_S,
        tslc_s=int(msg.tslc),
        flags=int(msg.flags),
    )


# --- parameters ---------------------------------------------------------------------------
class MavParamType(IntEnum):
    """MAV_PARAM_TYPE of the parameters the bridge sets."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamValue:
    """A PARAM_VALUE: one parameter as the autopilot holds it."""

    name: str
    value: float
    """The value (an int32 parameter decoded to its integer value)."""
    param_type: int


def encode_param_value(value: float, param_type: MavParamType) -> float:
    """The float that carries `value` in PARAM_SET.

    PX4 sends and takes integer parameters byte-wise: the int32's four bytes reinterpreted as
    a float32 (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), not converted.
    """
    if param_type == MavParamType.INT32:
        (as_float,) = struct.unpack("<f", struct.pack("<i", int(value)))
        return float(as_float)
    return float(value)


def decode_param_value(msg: Any) -> ParamValue:
    """PARAM_VALUE -> ParamValue (byte-wise int32 decoded, as `encode_param_value`)."""
    name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
    name = name.rstrip("\x00")
    value = float(msg.param_value)
    if int(msg.param_type) == MavParamType.INT32:
        value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return ParamValue(name=name, value=value, param_type=int(msg.param_type))
