"""The pure message builders: PX4's scalings and encodings, through an encode/decode round trip."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl import messages, px4
from sitl.geodesy import GeodeticPoint


def _round_trip(msg):
    encoder = mavlink2.MAVLink(None, 3, 1)
    (decoded,) = mavlink2.MAVLink(None).parse_buffer(msg.pack(encoder))
    assert decoded.get_srcSystem() == 3 and decoded.get_srcComponent() == 1
    assert decoded.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V2
    return decoded


def test_heartbeat_encodes_px4_custom_mode_and_armed_flag() -> None:
    hb = _round_trip(messages.heartbeat(px4.OFFBOARD, True))
    assert hb.custom_mode == 6 << 16
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mavlink2.MAV_STATE_ACTIVE
    hold = _round_trip(messages.heartbeat(px4.HOLD, False))
    assert hold.custom_mode == (4 << 16) | (3 << 24)
    assert not hold.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def test_global_position_int_scalings() -> None:
    p = GeodeticPoint(-33.8688197, 151.2092955, 58.25)
    g = _round_trip(
        messages.global_position_int(
            1234, point=p, home_alt_amsl_m=50.0, vel_ned_m_s=(1.234, -0.5, 0.25), yaw_rad=-math.pi / 2
        )
    )
    assert (g.lat, g.lon) == (-338688197, 1512092955)
    assert g.alt == 58250 and g.relative_alt == 8250
    assert (g.vx, g.vy, g.vz) == (123, -50, 25)
    assert g.hdg == 27000  # -90 deg is 270 deg, in [0, 36000)
    assert g.time_boot_ms == 1234


def test_gps_raw_int_course_unknown_when_still() -> None:
    p = GeodeticPoint(47.0, 8.0, 400.0)
    still = _round_trip(messages.gps_raw_int(5, point=p, vel_ned_m_s=(0.0, 0.0, 0.0), accuracy_m=0.5))
    assert still.cog == 65535 and still.fix_type == mavlink2.GPS_FIX_TYPE_3D_FIX
    assert still.h_acc == 500
    moving = _round_trip(messages.gps_raw_int(5, point=p, vel_ned_m_s=(0.0, -2.0, 0.0), accuracy_m=0.5))
    assert moving.cog == 27000 and moving.vel == 200


def test_attitude_tilt_follows_acceleration_and_is_capped() -> None:
    forward = _round_trip(messages.attitude(0, yaw_rad=0.0, accel_ned_m_s2=(2.0, 0.0, 0.0)))
    assert forward.pitch == pytest.approx(-math.atan2(2.0, 9.80665), rel=1e-6)  # nose down to speed up
    assert forward.roll == pytest.approx(0.0, abs=1e-7)
    hard = _round_trip(messages.attitude(0, yaw_rad=math.pi / 2, accel_ned_m_s2=(100.0, 0.0, 0.0)))
    assert hard.roll == pytest.approx(-messages.MAX_REPORTED_TILT_RAD, rel=1e-6)  # north is left when facing east


def test_home_position_and_autopilot_version() -> None:
    h = _round_trip(messages.home_position(GeodeticPoint(47.397742, 8.545594, 488.0), time_usec=7))
    assert (h.latitude, h.longitude, h.altitude) == (473977420, 85455940, 488000)
    assert (h.x, h.y, h.z) == (0.0, 0.0, 0.0)
    v = _round_trip(messages.autopilot_version(4))
    assert v.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert (v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF) == (1, 14)
    assert v.uid == messages.UID_BASE + 4


def test_sys_status_health_bits() -> None:
    bits = int(px4.ALL_SENSORS & ~px4.SensorBit.PREARM_CHECK)
    s = _round_trip(messages.sys_status(bits, voltage_v=16.0, current_a=10.0, remaining_frac=0.5))
    assert s.onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert not s.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert (s.voltage_battery, s.current_battery, s.battery_remaining) == (16000, 1000, 50)


def test_param_bytewise_encoding_round_trips() -> None:
    for value in (0, 4, -1, 10016):
        wire = px4.encode_param_value(px4.ParamType.INT32, value)
        assert px4.decode_param_value(px4.ParamType.INT32, wire) == value
    assert px4.encode_param_value(px4.ParamType.REAL32, 2.5) == 2.5
