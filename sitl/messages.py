"""Pure message builders: vehicle state in SI units -> MAVLink messages with PX4's scalings.

No state, no I/O: each function takes what the message says and returns the pymavlink message
object (not yet encoded; `sitl.link` encodes it with the vehicle's sequence counter). Every wire
integer goes through the named conversions of `sitl.geodesy` (degE7, mm, cm/s, cdeg).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sitl import px4
from sitl.geodesy import (
    DEG_TO_CDEG,
    INT16_MAX,
    UINT16_MAX,
    GeodeticPoint,
    deg_to_e7,
    m_s_to_cm_s,
    m_to_mm,
)
from sitl.kinematics import Vec3
from sitl.px4 import ModeFlag, Px4Mode

Message = mavlink2.MAVLink_message

GRAVITY_M_S2 = 9.80665
#: Reported tilt is capped (rad): a step change of velocity would otherwise read as 90 degrees.
MAX_REPORTED_TILT_RAD = math.radians(35.0)
#: PX4 1.14.0, FIRMWARE_VERSION_TYPE_OFFICIAL, packed as major.minor.patch.type bytes.
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | mavlink2.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
#: Board identity in AUTOPILOT_VERSION (3D Robotics' vendor id, PX4 FMUv2's product id).
VENDOR_ID, PRODUCT_ID = 0x26AC, 0x0011
UID_BASE = 0x5C0FFEE000000000
#: GPS_RAW_INT.cog when the course is unknown (below this ground speed, m/s).
COG_UNKNOWN = UINT16_MAX
COG_MIN_SPEED_M_S = 0.1
MAVLINK_VERSION = 3


def cdeg_0_36000(angle_rad: float) -> int:
    """An angle as MAVLink's centidegrees in [0, 36000)."""
    return int(round(math.degrees(angle_rad) % 360.0 * DEG_TO_CDEG)) % 36000


def heartbeat(mode: Px4Mode, armed: bool) -> Message:
    """PX4's HEARTBEAT: quadrotor, PX4 autopilot, base_mode flags, custom_mode main/sub mode."""
    base = ModeFlag.CUSTOM_MODE_ENABLED | ModeFlag.STABILIZE_ENABLED
    if mode.main in (px4.MainMode.AUTO, px4.MainMode.OFFBOARD):
        base |= ModeFlag.AUTO_ENABLED | ModeFlag.GUIDED_ENABLED
    elif mode.main == px4.MainMode.POSCTL:
        base |= ModeFlag.GUIDED_ENABLED | ModeFlag.MANUAL_INPUT_ENABLED
    if armed:
        base |= ModeFlag.SAFETY_ARMED
    status = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_PX4,
        int(base),
        mode.custom_mode,
        status,
        MAVLINK_VERSION,
    )


def sys_status(health_bits: int, *, voltage_v: float, current_a: float, remaining_frac: float) -> Message:
    """SYS_STATUS: every simulated sensor present and enabled; `health_bits` says which are healthy."""
    present = int(px4.ALL_SENSORS)
    return mavlink2.MAVLink_sys_status_message(
        present,
        present,
        int(health_bits),
        200,
        int(voltage_v * 1000),
        int(current_a * 100),
        int(round(remaining_frac * 100)),
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def extended_sys_state(landed_state: px4.LandedState) -> Message:
    return mavlink2.MAVLink_extended_sys_state_message(mavlink2.MAV_VTOL_STATE_UNDEFINED, int(landed_state))


def attitude(time_boot_ms: int, *, yaw_rad: float, accel_ned_m_s2: Vec3) -> Message:
    """ATTITUDE with roll / pitch as a multicopter would tilt for `accel_ned_m_s2` (capped)."""
    an, ae, _ = accel_ned_m_s2
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    a_fwd = cy * an + sy * ae
    a_right = -sy * an + cy * ae
    cap = MAX_REPORTED_TILT_RAD
    pitch = max(-cap, min(cap, -math.atan2(a_fwd, GRAVITY_M_S2)))
    roll = max(-cap, min(cap, math.atan2(a_right, GRAVITY_M_S2)))
    return mavlink2.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw_rad, 0.0, 0.0, 0.0)


def local_position_ned(time_boot_ms: int, *, pos_ned_m: Vec3, vel_ned_m_s: Vec3) -> Message:
    return mavlink2.MAVLink_local_position_ned_message(time_boot_ms, *pos_ned_m, *vel_ned_m_s)


def global_position_int(
    time_boot_ms: int, *, point: GeodeticPoint, home_alt_amsl_m: float, vel_ned_m_s: Vec3, yaw_rad: float
) -> Message:
    vn, ve, vd = vel_ned_m_s
    return mavlink2.MAVLink_global_position_int_message(
        time_boot_ms,
        deg_to_e7(point.lat_deg),
        deg_to_e7(point.lon_deg),
        m_to_mm(point.alt_amsl_m),
        m_to_mm(point.alt_amsl_m - home_alt_amsl_m),
        m_s_to_cm_s(vn),
        m_s_to_cm_s(ve),
        m_s_to_cm_s(vd),
        cdeg_0_36000(yaw_rad),
    )


def gps_raw_int(time_usec: int, *, point: GeodeticPoint, vel_ned_m_s: Vec3, accuracy_m: float) -> Message:
    """A healthy 3D fix with 12 satellites; `accuracy_m` fills h_acc / v_acc."""
    vn, ve, _ = vel_ned_m_s
    speed = math.hypot(vn, ve)
    cog = cdeg_0_36000(math.atan2(ve, vn)) if speed > COG_MIN_SPEED_M_S else COG_UNKNOWN
    acc_mm = m_to_mm(accuracy_m)
    return mavlink2.MAVLink_gps_raw_int_message(
        time_usec,
        mavlink2.GPS_FIX_TYPE_3D_FIX,
        deg_to_e7(point.lat_deg),
        deg_to_e7(point.lon_deg),
        m_to_mm(point.alt_amsl_m),
        80,
        120,
        m_s_to_cm_s(speed, low=0, high=UINT16_MAX - 1),
        cog,
        12,
        m_to_mm(point.alt_amsl_m),
        acc_mm,
        acc_mm,
        200,
        0,
        0,
    )


def home_position(home: GeodeticPoint, *, time_usec: int) -> Message:
    """HOME_POSITION: the home, which is also the local frame's origin (x = y = z = 0)."""
    return mavlink2.MAVLink_home_position_message(
        deg_to_e7(home.lat_deg),
        deg_to_e7(home.lon_deg),
        m_to_mm(home.alt_amsl_m),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        time_usec,
    )


def battery_status(
    *, voltage_v: float, current_a: float, remaining_frac: float, capacity_mah: float, endurance_s: float
) -> Message:
    voltages = [int(voltage_v * 1000)] + [UINT16_MAX] * 9  # total in cell 0, as PX4 does
    return mavlink2.MAVLink_battery_status_message(
        0,
        mavlink2.MAV_BATTERY_FUNCTION_ALL,
        mavlink2.MAV_BATTERY_TYPE_LIPO,
        INT16_MAX,
        voltages,
        int(current_a * 100),
        int((1.0 - remaining_frac) * capacity_mah),
        -1,
        int(round(remaining_frac * 100)),
        int(remaining_frac * endurance_s),
        mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
        [0, 0, 0, 0],
        0,
        0,
    )


def autopilot_version(system_id: int) -> Message:
    uid = UID_BASE + system_id
    return mavlink2.MAVLink_autopilot_version_message(
        CAPABILITIES,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        VENDOR_ID,
        PRODUCT_ID,
        uid,
        list(uid.to_bytes(8, "little")) + [0] * 10,
    )


def system_time(time_boot_ms: int) -> Message:
    return mavlink2.MAVLink_system_time_message(0, time_boot_ms)


def vfr_hud(*, vel_ned_m_s: Vec3, yaw_rad: float, alt_amsl_m: float, armed: bool) -> Message:
    vn, ve, vd = vel_ned_m_s
    speed = math.hypot(vn, ve)
    return mavlink2.MAVLink_vfr_hud_message(
        speed,
        speed,
        cdeg_0_36000(yaw_rad) // 100,
        50 if armed else 0,
        alt_amsl_m,
        -vd,
    )
