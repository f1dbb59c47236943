"""Codecs, byte for byte: setpoint type_mask bits, frame and field order; telemetry scalings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink import codecs


def _mav() -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = False
    return mav


def _roundtrip(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Pack with pymavlink as a vehicle would and parse it back (a real wire round trip)."""
    sender = _mav()
    buf = msg.pack(sender)
    parsed = _mav().parse_buffer(buf)
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


def test_velocity_only_type_mask_is_0x0dc7_ignoring_position_accel_and_yaw() -> None:
    mask = int(codecs.VELOCITY_ONLY_TYPE_MASK)
    assert mask == 0x0DC7 == 3527
    # bits 0-2 position, 6-8 acceleration, 10-11 yaw and yaw rate set; 3-5 velocity and 9 force clear
    assert [bool(mask & (1 << b)) for b in range(12)] == [
        True,
        True,
        True,
        False,
        False,
        False,
        True,
        True,
        True,
        False,
        True,
        True,
    ]
    assert mask == (
        mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    )


def test_velocity_setpoint_goes_on_the_wire_in_local_ned_with_the_velocity_only_mask() -> None:
    sp = codecs.velocity_setpoint(np.array([1.5, -2.25, 0.5]), target_system=3, time_boot_ms=12345)
    wire = _roundtrip(mavlink.MAVLink_set_position_target_local_ned_message(*sp.as_args()))
    assert wire.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert wire.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED == 1
    assert wire.type_mask == 3527
    assert (wire.target_system, wire.target_component, wire.time_boot_ms) == (3, 1, 12345)
    assert (wire.vx, wire.vy, wire.vz) == (1.5, -2.25, 0.5)  # exactly representable in float32
    # Payload layout of message 84: time_boot_ms u32 first, type_mask u16 after the 11 floats.
    frame = bytes(wire.get_msgbuf())
    assert frame[0] == 0xFD and frame[7:10] == (84).to_bytes(3, "little")  # MAVLink 2, msgid 84
    payload = frame[10 : 10 + frame[1]]
    assert payload[0:4] == (12345).to_bytes(4, "little")
    assert payload[48:50] == (3527).to_bytes(2, "little")
    assert payload[50:53] == bytes([3, 1, 1])


def test_velocity_setpoint_refuses_non_finite_values() -> None:
    with pytest.raises(ValueError, match="finite"):
        codecs.velocity_setpoint(np.array([math.nan, 0.0, 0.0]), target_system=1)


@settings(deadline=None, max_examples=50)
@given(
    alt=st.floats(-100, 500),
    target=st.floats(-100, 500),
    gain=st.floats(0.1, 5.0),
    vmax=st.floats(0.1, 5.0),
)
def test_altitude_hold_climbs_toward_target_within_speed_limit(
    alt: float, target: float, gain: float, vmax: float
) -> None:
    vz_down = codecs.altitude_hold_vz_ned_m_s(alt, target, gain_per_s=gain, max_speed_m_s=vmax)
    assert abs(vz_down) <= vmax + 1e-12
    if target > alt + 1e-9:
        assert vz_down < 0  # climbing is negative down-velocity
    elif target < alt - 1e-9:
        assert vz_down > 0


def test_global_position_int_scalings() -> None:
    msg = mavlink.MAVLink_global_position_int_message(
        time_boot_ms=2500,
        lat=473977420,
        lon=85455940,
        alt=488123,
        relative_alt=10250,
        vx=-150,
        vy=275,
        vz=-20,
        hdg=9000,
    )
    gp = codecs.decode_global_position(_roundtrip(msg))
    assert gp.time_boot_s == 2.5
    assert gp.lat_deg == pytest.approx(47.397742, abs=1e-9)
    assert gp.lon_deg == pytest.approx(8.545594, abs=1e-9)
    assert gp.alt_amsl_m == pytest.approx(488.123)
    assert gp.relative_alt_m == pytest.approx(10.25)
    assert gp.vel_ned_m_s == pytest.approx((-1.5, 2.75, -0.2))
    assert gp.heading_deg == pytest.approx(90.0)
    unknown = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 65535)
    assert codecs.decode_global_position(_roundtrip(unknown)).heading_deg is None


def test_home_and_local_position_decode_to_metres() -> None:
    home = mavlink.MAVLink_home_position_message(
        latitude=-337000000,
        longitude=1512000000,
        altitude=25000,
        x=0.5,
        y=-0.25,
        z=0.0,
        q=[1, 0, 0, 0],
        approach_x=0,
        approach_y=0,
        approach_z=0,
    )
    h = codecs.decode_home_position(_roundtrip(home))
    assert (h.lat_deg, h.lon_deg, h.alt_amsl_m) == pytest.approx((-33.7, 151.2, 25.0))
    assert h.pos_ned_m == (0.5, -0.25, 0.0)
    local = codecs.decode_local_position(
        _roundtrip(mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -10.0, 0.5, -0.5, 0.0))
    )
    assert local.pos_ned_m == (1.0, 2.0, -10.0) and local.vel_ned_m_s == (0.5, -0.5, 0.0)


def test_adsb_vehicle_decodes_velocity_from_heading_and_speed() -> None:
    msg = mavlink.MAVLink_adsb_vehicle_message(
        ICAO_address=0xABC123,
        lat=473977420,
        lon=85455940,
        altitude_type=1,
        altitude=498000,
        heading=9000,
        hor_velocity=250,
        ver_velocity=-50,
        callsign=b"SWB-3",
        emitter_type=14,
        tslc=1,
        flags=int(
            codecs.AdsbFlags.VALID_COORDS
            | codecs.AdsbFlags.VALID_ALTITUDE
            | codecs.AdsbFlags.VALID_HEADING
            | codecs.AdsbFlags.VALID_VELOCITY
        ),
        squawk=0,
    )
    tr = codecs.decode_traffic_report(_roundtrip(msg))
    assert tr.icao_address == 0xABC123 and tr.callsign == "SWB-3"
    assert tr.alt_m == pytest.approx(498.0) and tr.ver_speed_up_m_s == pytest.approx(-0.5)
    assert tr.has_position
    vn, ve = tr.vel_ne_m_s
    assert vn == pytest.approx(0.0, abs=1e-9) and ve == pytest.approx(2.5)


def test_adsb_without_valid_velocity_reports_zero_velocity() -> None:
    msg = mavlink.MAVLink_adsb_vehicle_message(
        1, 0, 0, 1, 0, 4500, 300, 0, b"X", 0, 0, int(codecs.AdsbFlags.VALID_COORDS), 0
    )
    assert codecs.decode_traffic_report(_roundtrip(msg)).vel_ne_m_s == (0.0, 0.0)


def test_set_message_interval_is_in_microseconds() -> None:
    cmd = codecs.set_message_interval(codecs.MessageId.GLOBAL_POSITION_INT, 20.0)
    assert cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmd.params[:2] == (33.0, 50000.0)
    with pytest.raises(ValueError):
        codecs.set_message_interval(33, 0.0)


def test_sys_status_names_unhealthy_required_sensors() -> None:
    present = 0b101111
    status = codecs.SysStatus(present, present, present & ~32, 90)
    assert status.unhealthy_sensors() == ["GPS"]
    assert codecs.SysStatus(present, present, present, 90).unhealthy_sensors() == []


def test_heartbeat_armed_flag_and_ids_from_header() -> None:
    msg = mavlink.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3)
    hb = codecs.decode_heartbeat(_roundtrip(msg))
    assert hb.armed and hb.system_id == 1 and hb.autopilot == codecs.MavAutopilot.PX4
