"""PX4 strategy: custom_mode encoding of main and sub modes, and the commands it builds."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.autopilots import autopilot_for, px4
from bridge.mavlink.codecs import Heartbeat, MavCmd


def _hb(custom_mode: int, *, base_mode: int = 1 | 128, autopilot: int = 12) -> Heartbeat:
    return Heartbeat(1, 1, autopilot, 2, base_mode, custom_mode, 4)


def test_known_px4_custom_modes_match_px4_custom_mode_h() -> None:
    # main mode in byte 2, sub mode in byte 3 (px4_custom_mode.h)
    assert px4.encode_custom_mode(px4.OFFBOARD) == 0x00060000 == 393216
    assert px4.encode_custom_mode(px4.HOLD) == 0x03040000 == 50593792
    assert px4.encode_custom_mode(px4.LAND) == 0x06040000
    assert px4.encode_custom_mode(px4.TAKEOFF) == 0x02040000
    assert px4.encode_custom_mode(px4.POSCTL) == 0x00030000


@settings(deadline=None, max_examples=100)
@given(main=st.integers(0, 255), sub=st.integers(0, 255), low=st.integers(0, 0xFFFF))
def test_custom_mode_round_trip_ignores_reserved_low_bytes(main: int, sub: int, low: int) -> None:
    mode = px4.Px4Mode(main, sub)
    assert px4.decode_custom_mode(px4.encode_custom_mode(mode) | low) == mode


def test_mode_names_and_predicates() -> None:
    ap = px4.Px4Autopilot()
    assert ap.mode_name(_hb(0x03040000)) == "AUTO.LOITER" and ap.is_hold(_hb(0x03040000))
    assert ap.mode_name(_hb(0x00060000)) == "OFFBOARD" and ap.is_offboard(_hb(0x00060000))
    assert not ap.is_offboard(_hb(0x00060000, base_mode=128))  # custom-mode flag clear
    assert px4.Px4Mode(42).name == "MODE(42.0)"


def test_set_mode_command_sends_custom_flag_main_and_sub() -> None:
    cmd = px4.Px4Autopilot().set_hold()
    assert cmd.command == MavCmd.DO_SET_MODE == 176
    assert cmd.params[:3] == (1.0, 4.0, 3.0)
    assert px4.Px4Autopilot().set_offboard().params[:3] == (1.0, 6.0, 0.0)


def test_arm_disarm_takeoff_land_commands() -> None:
    ap = px4.Px4Autopilot()
    assert ap.arm().command == 400 and ap.arm().params[0] == 1.0
    assert ap.disarm().params[:2] == (0.0, 0.0)
    assert ap.disarm(force=True).params[1] == 21196.0
    takeoff = ap.takeoff(alt_amsl_m=512.5)
    assert takeoff.command == MavCmd.NAV_TAKEOFF and takeoff.params[6] == 512.5
    assert math.isnan(takeoff.params[4]) and math.isnan(takeoff.params[5])
    assert ap.land().command == MavCmd.NAV_LAND


def test_autopilot_detection_from_heartbeat_field() -> None:
    assert isinstance(autopilot_for(_hb(0)), px4.Px4Autopilot)
    assert autopilot_for(_hb(0, autopilot=3)).name == "ArduPilot"


def test_encode_refuses_out_of_range_modes() -> None:
    with pytest.raises(ValueError):
        px4.encode_custom_mode(px4.Px4Mode(256))
