"""PX4's MAVLink conventions the simulator emulates: modes, custom_mode encoding, parameters.

PX4 packs its mode into HEARTBEAT.custom_mode as `main_mode << 16 | sub_mode << 24`
(px4_custom_mode.h); MAV_CMD_DO_SET_MODE carries the same main and sub mode in param2 / param3.
MAVLink constants come from pymavlink's common dialect, wrapped in IntEnums (STYLE.md).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from types import MappingProxyType

from pymavlink.dialects.v20 import common as mavlink2


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode: main mode and (for AUTO) sub mode."""

    main: MainMode
    sub: AutoSubMode = AutoSubMode.NONE

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode encoding."""
        return (int(self.main) << 16) | (int(self.sub) << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        """Decode HEARTBEAT.custom_mode; raises ValueError for modes PX4 does not define."""
        main = MainMode((custom_mode >> 16) & 0xFF)
        sub = AutoSubMode((custom_mode >> 24) & 0xFF) if main == MainMode.AUTO else AutoSubMode.NONE
        return cls(main, sub)

    @property
    def name(self) -> str:
        """PX4's display name, e.g. 'AUTO.LOITER'."""
        return f"AUTO.{self.sub.name}" if self.main == MainMode.AUTO else self.main.name


HOLD = Px4Mode(MainMode.AUTO, AutoSubMode.LOITER)
TAKEOFF = Px4Mode(MainMode.AUTO, AutoSubMode.TAKEOFF)
LAND = Px4Mode(MainMode.AUTO, AutoSubMode.LAND)
RTL = Px4Mode(MainMode.AUTO, AutoSubMode.RTL)
OFFBOARD = Px4Mode(MainMode.OFFBOARD)
POSCTL = Px4Mode(MainMode.POSCTL)
READY = Px4Mode(MainMode.AUTO, AutoSubMode.READY)

#: The modes this simulator can fly; others are answered MAV_RESULT_UNSUPPORTED.
SUPPORTED_MODES = frozenset({HOLD, TAKEOFF, LAND, RTL, OFFBOARD, POSCTL})


class MavResult(IntEnum):
    ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink2.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink2.MAV_RESULT_FAILED


class ModeFlag(IntFlag):
    CUSTOM_MODE_ENABLED = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    AUTO_ENABLED = mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    GUIDED_ENABLED = mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    STABILIZE_ENABLED = mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    MANUAL_INPUT_ENABLED = mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


class SensorBit(IntFlag):
    """MAV_SYS_STATUS_SENSOR bits the simulator reports (present, enabled and healthy)."""

    GYRO = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    ACCEL = mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    MAG = mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    ABS_PRESSURE = mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    GPS = mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    ANGULAR_RATE_CONTROL = mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    ATTITUDE_STABILIZATION = mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    YAW_POSITION = mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    Z_ALTITUDE_CONTROL = mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    XY_POSITION_CONTROL = mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    MOTOR_OUTPUTS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    AHRS = mavlink2.MAV_SYS_STATUS_AHRS
    BATTERY = mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
    PREARM_CHECK = mavlink2.MAV_SYS_STATUS_PREARM_CHECK


ALL_SENSORS = SensorBit(sum(int(bit) for bit in SensorBit))


class LandedState(IntEnum):
    UNDEFINED = mavlink2.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink2.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink2.MAV_LANDED_STATE_LANDING


class ParamType(IntEnum):
    INT32 = mavlink2.MAV_PARAM_TYPE_INT32
    REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


class ObLossAction(IntEnum):
    """COM_OBL_RC_ACT: what PX4 does when the offboard setpoints stop (PX4 1.17 values)."""

    POSITION = 0  #: position mode; without RC sticks PX4 1.17 carries out NAV_RCL_ACT
    ALTITUDE = 1  #: altitude mode; without RC, NAV_RCL_ACT
    MANUAL = 2  #: stabilized (manual before 1.16); without RC, NAV_RCL_ACT
    RETURN = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7


class RcLossAction(IntEnum):
    """NAV_RCL_ACT (PX4's gcs_connection_loss_failsafe_mode)."""

    DISABLED = 0
    HOLD = 1
    RETURN = 2
    LAND = 3
    TERMINATE = 5
    DISARM = 6


#: Magic param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
FORCE_DISARM_MAGIC = 21196

#: Parameters a client may read or set: name -> (type, default). Values as in PX4 1.14 unless noted.
DEFAULT_PARAMS: Mapping[str, tuple[ParamType, float]] = MappingProxyType(
    {
        "COM_OF_LOSS_T": (ParamType.REAL32, 1.0),
        "COM_OBL_RC_ACT": (ParamType.INT32, 0),
        "COM_DISARM_LAND": (ParamType.REAL32, 2.0),
        "COM_DISARM_PRFLT": (ParamType.REAL32, 10.0),
        "COM_RC_IN_MODE": (ParamType.INT32, 4),  # 4 = no RC checks, as a companion-only vehicle
        "NAV_RCL_ACT": (ParamType.INT32, 2),  # Return; what COM_OBL_RC_ACT 0-2 fall to without RC
        "NAV_DLL_ACT": (ParamType.INT32, 0),
        "MIS_TAKEOFF_ALT": (ParamType.REAL32, 2.5),
        "MPC_XY_VEL_MAX": (ParamType.REAL32, 12.0),
        "MPC_Z_VEL_MAX_UP": (ParamType.REAL32, 3.0),
        "MPC_Z_VEL_MAX_DN": (ParamType.REAL32, 1.5),
        "MPC_TKO_SPEED": (ParamType.REAL32, 1.5),
        "MPC_LAND_SPEED": (ParamType.REAL32, 0.7),
        "RTL_RETURN_ALT": (ParamType.REAL32, 30.0),  # as PX4 v1.17 SITL reads it
        "RTL_CONE_ANG": (ParamType.INT32, 45),
        "RTL_MIN_DIST": (ParamType.REAL32, 10.0),
        "MPC_XY_VEL_P_ACC": (ParamType.REAL32, 1.8),
        "MPC_XY_VEL_I_ACC": (ParamType.REAL32, 0.4),
        "MPC_XY_VEL_D_ACC": (ParamType.REAL32, 0.2),
        "MPC_Z_VEL_P_ACC": (ParamType.REAL32, 4.0),
        "MPC_Z_VEL_I_ACC": (ParamType.REAL32, 2.0),
        "MPC_TILTMAX_AIR": (ParamType.REAL32, 45.0),
        "MPC_ACC_UP_MAX": (ParamType.REAL32, 4.0),
        "MPC_ACC_DOWN_MAX": (ParamType.REAL32, 3.0),
        "SIH_KDV": (ParamType.REAL32, 1.0),  # PX4 SIH's linear drag (N/(m/s)) on its 1 kg airframe
        "NAV_ACC_RAD": (ParamType.REAL32, 2.0),
        "MAV_SYS_ID": (ParamType.INT32, 1),
        "MAV_TYPE": (ParamType.INT32, mavlink2.MAV_TYPE_QUADROTOR),
        "SYS_AUTOSTART": (ParamType.INT32, 10016),
        "SYS_HITL": (ParamType.INT32, 0),
        "CAL_GYRO0_ID": (ParamType.INT32, 1),
        "CAL_ACC0_ID": (ParamType.INT32, 1),
        "CAL_MAG0_ID": (ParamType.INT32, 1),
        "SENS_BOARD_ROT": (ParamType.INT32, 0),
        "BAT1_N_CELLS": (ParamType.INT32, 4),
        "BAT1_CAPACITY": (ParamType.REAL32, 5000.0),
        # The geofence (PX4 v1.17 defaults, read back from its SITL): GF_ACTION 0 none, 1 warning,
        # 2 Hold, 3 Return, 4 terminate, 5 Land; GF_PREDICT tests the braking point; GF_SOURCE
        # 0 the position estimate, 1 GPS (the same position here); 0 m disables the distances.
        "GF_ACTION": (ParamType.INT32, 2),
        "GF_MAX_HOR_DIST": (ParamType.REAL32, 0.0),
        "GF_MAX_VER_DIST": (ParamType.REAL32, 0.0),
        "GF_PREDICT": (ParamType.INT32, 0),
        "GF_SOURCE": (ParamType.INT32, 0),
        # What GF_PREDICT's braking distance uses (PX4 v1.17 defaults).
        "MPC_ACC_HOR": (ParamType.REAL32, 3.0),
        "MPC_ACC_HOR_MAX": (ParamType.REAL32, 5.0),
        "MPC_JERK_AUTO": (ParamType.REAL32, 4.0),
    }
)


def encode_param_value(param_type: ParamType, value: float) -> float:
    """PX4 sends integer parameters byte-wise in PARAM_VALUE's float
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the int32's bytes reinterpreted as float32."""
    if param_type == ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(param_type: ParamType, wire_value: float) -> float:
    """Inverse of `encode_param_value` for PARAM_SET."""
    if param_type == ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(wire_value)
