"""PX4 behaviour over real UDP: offboard rules, arming rules, modes, commands, parameters, telemetry."""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pyproj import Geod

from sitl.manifest import Faults
from sitl.px4 import HOLD, OFFBOARD, MainMode, Px4Mode
from tests.sitl.conftest import FAST_PARAMS, HOME, POSITION_ONLY_MASK, fly_to_hold, wait_until

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
#: Margin on COM_OF_LOSS_T we allow for the failsafe: one physics tick (20 ms) plus scheduling.
FAILSAFE_MARGIN_S = 0.15


def test_heartbeat_is_px4_quadrotor_in_hold(sim_factory) -> None:
    sim, (c,) = sim_factory()
    hb = c.wait_for("HEARTBEAT")
    assert hb is not None
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert Px4Mode.from_custom_mode(hb.custom_mode) == HOLD
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def _check_global_matches_local(c) -> None:
    """GLOBAL_POSITION_INT and LOCAL_POSITION_NED agree through an independent geodesic (pyproj.Geod)."""
    lpn = c.wait_for("LOCAL_POSITION_NED")
    gpi = c.wait_for("GLOBAL_POSITION_INT", predicate=lambda m: m.time_boot_ms == lpn.time_boot_ms)
    geod = Geod(ellps="WGS84")
    az, _, dist = geod.inv(HOME.lon_deg, HOME.lat_deg, gpi.lon / 1e7, gpi.lat / 1e7)
    n = dist * math.cos(math.radians(az))
    e = dist * math.sin(math.radians(az))
    assert (n, e) == pytest.approx((lpn.x, lpn.y), abs=0.02)
    assert gpi.relative_alt / 1000 == pytest.approx(-lpn.z, abs=0.005)
    assert gpi.alt / 1000 == pytest.approx(HOME.alt_amsl_m - lpn.z, abs=0.005)
    assert (gpi.vx / 100, gpi.vy / 100) == pytest.approx((lpn.vx, lpn.vy), abs=0.01)


def test_offboard_rules_failsafe_and_rtl_in_one_flight(sim_factory) -> None:
    # COM_OBL_RC_ACT = 5 (Hold): PX4's default (0, position) carries out NAV_RCL_ACT (Return)
    # without RC, which tests/conformance checks; this flight checks the Hold path.
    sim, clients = sim_factory(2, spacing_m=20.0, params={**FAST_PARAMS, "COM_OBL_RC_ACT": 5})
    c = clients[0]
    fly_to_hold(c, sim)
    # 1. Armed in the air, OFFBOARD without a recent setpoint: PX4 v1.17 acknowledges it and
    #    stays in Hold (tests/conformance measured it on PX4).
    assert c.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    c.pump(0.2)
    assert sim.truth(1).mode == "AUTO.LOITER"
    assert sim.vehicle(1).events.offboard_denied == 1
    # 2. One setpoint within COM_OF_LOSS_T is enough (PX4 checks its age, not a stream length).
    c.velocity(0.0, 0.0, 0.0)
    assert c.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    assert sim.truth(1).mode == "OFFBOARD"
    # 3. The setpoints are flown through PX4's velocity loop: the direction at once, most of the
    #    speed within three seconds.
    start = sim.truth(1).pos_ned_m
    c.stream_velocity(1.5, 2.0, 0.0, 3.0)
    c.velocity(1.5, 2.0, 0.0)
    t = sim.truth(1)
    assert t.mode == "OFFBOARD"
    vn, ve, vd = t.vel_ned_m_s
    assert math.degrees(abs(math.atan2(ve, vn) - math.atan2(2.0, 1.5))) < 3.0
    assert 0.7 * 2.5 < math.hypot(vn, ve) <= 2.5 + 0.05 and abs(vd) < 0.1
    assert 2.0 < t.pos_ned_m[1] - start[1] < 6.0
    _check_global_matches_local(c)
    # Vehicle 2's traffic receiver reports vehicle 1 with its course and speed.
    c2 = clients[1]
    # (reports queued while it accelerated are older: wait for one at most of its speed)
    report = c2.wait_for("ADSB_VEHICLE", 2.0, lambda m: m.ICAO_address == 0xC0FFEE01 and m.hor_velocity > 0.7 * 250)
    assert report is not None
    assert report.hor_velocity <= 255 and abs(report.ver_velocity) <= 20
    assert report.heading == pytest.approx(math.degrees(math.atan2(2.0, 1.5)) * 100, abs=300)
    # Vehicle 2's local frame has its own origin: its spawn point 20 m east.
    t2 = sim.truth(2)
    assert t2.pos_ned_m == (0.0, 0.0, 0.0)
    _, _, d12 = Geod(ellps="WGS84").inv(HOME.lon_deg, HOME.lat_deg, t2.lon_deg, t2.lat_deg)
    assert d12 == pytest.approx(20.0, abs=0.01)
    # 4. Cut the stream: within COM_OF_LOSS_T (+ margin) the vehicle leaves OFFBOARD for Hold.
    last_sent = c.last_setpoint_sent_s
    assert wait_until(lambda: sim.truth(1).mode != "OFFBOARD", 3.0, poll_s=0.005)
    measured_s = time.monotonic() - last_sent
    v = sim.vehicle(1)
    internal_s = v.events.last_failsafe_s - v.sp_last_s  # simulation clock: loss_t + <= 1 tick
    assert 1.0 < internal_s <= 1.0 + 0.02 + 1e-6, internal_s
    assert 1.0 <= measured_s <= 1.0 + FAILSAFE_MARGIN_S, measured_s
    assert sim.truth(1).mode == "AUTO.LOITER"
    assert v.events.offboard_failsafes == 1
    time.sleep(4.0)
    assert math.hypot(*sim.truth(1).vel_ned_m_s) < 0.15  # Hold brakes (PX4's velocity loop) and stays
    # 5. Disarming in the air is denied.
    assert c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0).result == mavlink2.MAV_RESULT_DENIED
    # 6. RTL: back home, lands, disarms itself (COM_DISARM_LAND).
    assert c.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
    assert wait_until(lambda: sim.truth(1).landed, 30.0)
    assert math.hypot(*sim.truth(1).pos_ned_m[:2]) < 0.3
    assert wait_until(lambda: not sim.truth(1).armed, 1.5)


def test_position_setpoints_then_com_obl_rc_act_land(sim_factory) -> None:
    from tests.sitl.conftest import FAST_PARAMS, POSITION_ONLY_MASK

    sim, (c,) = sim_factory(params={**FAST_PARAMS, "COM_OBL_RC_ACT": 4})
    fly_to_hold(c, sim)
    target = (1.5, -1.0, -2.0)

    def send_target() -> None:
        c.send(
            mavlink2.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, *target, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    end = time.monotonic() + 1.1
    while time.monotonic() < end:
        send_target()
        c.pump(0.05)
    assert c.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    # A position-only type_mask: the vehicle goes to the point and holds it.
    end = time.monotonic() + 6.0
    while time.monotonic() < end and math.dist(sim.truth(1).pos_ned_m, target) > 0.25:
        send_target()
        c.pump(0.05)
    assert math.dist(sim.truth(1).pos_ned_m, target) <= 0.25
    # Stop the stream: COM_OBL_RC_ACT = 4 lands.
    assert wait_until(lambda: sim.truth(1).mode == "AUTO.LAND", 2.0)
    # A forced disarm (param2 = 21196) is accepted in the air; the vehicle drops.
    arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert c.command(arm, 0.0, 21196.0).result == ACCEPTED
    assert not sim.truth(1).armed and not sim.truth(1).landed
    assert wait_until(lambda: sim.truth(1).landed, 2.0)


def test_arming_denied_by_refuse_arm_fault_and_prearm_bit_cleared(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(refuse_arm=True))
    status = c.wait_for("SYS_STATUS")
    assert not status.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert c.arm().result == mavlink2.MAV_RESULT_DENIED
    assert not sim.truth(1).armed


def test_healthy_vehicle_reports_prearm_and_sensors_ok(sim_factory) -> None:
    sim, (c,) = sim_factory()
    status = c.wait_for("SYS_STATUS")
    for bit in (
        mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
        mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG,
        mavlink2.MAV_SYS_STATUS_SENSOR_GPS,
        mavlink2.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert status.onboard_control_sensors_present & bit
        assert status.onboard_control_sensors_health & bit


def test_land_then_auto_disarm(sim_factory) -> None:
    sim, (c,) = sim_factory()
    fly_to_hold(c, sim)
    assert c.command(mavlink2.MAV_CMD_NAV_LAND).result == ACCEPTED
    ext = c.wait_for("EXTENDED_SYS_STATE", 2.0, lambda m: m.landed_state == mavlink2.MAV_LANDED_STATE_LANDING)
    assert ext is not None
    assert wait_until(lambda: sim.truth(1).landed, 8.0)  # 2.5 m at MPC_LAND_SPEED
    assert sim.truth(1).armed
    # COM_DISARM_LAND = 0.5 s here, after PX4's land detector (LAND_DETECT_DELAY_S = 0.4 s).
    assert wait_until(lambda: not sim.truth(1).armed, 1.5)
    # Disarmed, PX4 v1.17 returns to the last mode a client chose that allows arming (here the
    # boot Hold): AUTO.LAND > AUTO.LOITER, as the PX4 fault campaign recorded it.
    assert wait_until(lambda: sim.truth(1).mode == "AUTO.LOITER", 0.5)


def test_takeoff_acknowledged_but_not_flown_when_disarmed_and_unknown_command_unsupported(sim_factory) -> None:
    sim, (c,) = sim_factory()
    assert c.takeoff().result == mavlink2.MAV_RESULT_ACCEPTED  # as PX4 v1.17 answers
    c.pump(0.5)
    assert sim.truth(1).landed and not sim.truth(1).armed
    assert c.command(mavlink2.MAV_CMD_DO_SET_SERVO, 1, 1500).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_params_list_read_set_with_px4_bytewise_ints(sim_factory) -> None:
    sim, (c,) = sim_factory()
    c.pump(0.2)
    c.send(mavlink2.MAVLink_param_request_list_message(1, 1))
    values = {}
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        for _, m in c.pump(0.05):
            if m.get_type() == "PARAM_VALUE":
                values[m.param_id] = m
        if values and len(values) == next(iter(values.values())).param_count:
            break
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    rc_act = values["COM_OBL_RC_ACT"]
    assert rc_act.param_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", rc_act.param_value))[0] == 0
    c.send(mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, mavlink2.MAV_PARAM_TYPE_REAL32))
    echoed = c.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert echoed.param_value == pytest.approx(2.5)
    c.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    read = c.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert read.param_value == pytest.approx(2.5)
    assert sim.vehicle(1).params["COM_OF_LOSS_T"] == pytest.approx(2.5)


def test_message_interval_and_request_message(sim_factory) -> None:
    sim, (c,) = sim_factory()
    c.pump(0.3)
    ack = c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HOME_POSITION, 100_000)
    assert ack.result == ACCEPTED
    got = c.pump(1.0)
    n_home = sum(1 for _, m in got if m.get_type() == "HOME_POSITION")
    assert 8 <= n_home <= 12
    ack = c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert ack.result == ACCEPTED
    c.pump(0.2)
    assert not any(m.get_type() == "ATTITUDE" for _, m in c.pump(0.5))
    ack = c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ACCEPTED
    version = c.wait_for("AUTOPILOT_VERSION", 1.0)
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 9999).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_garbage_and_unknown_messages_do_not_break_the_vehicle(sim_factory) -> None:
    sim, (c,) = sim_factory()
    c.pump(0.3)
    for junk in (b"\x00" * 40, b"\xfd\xff\xff" + bytes(range(200)), b"hello", b"\xfe\x09" + b"\x01" * 20):
        c.sock.sendto(junk, c.vehicle_addr)
    c.send(mavlink2.MAVLink_debug_message(0, 1, 2.0))  # a type nobody handles: warns once
    c.send(mavlink2.MAVLink_debug_message(0, 1, 2.0))
    assert wait_until(lambda: sim.link(1).counters.bad_messages_in >= 1, 1.0)
    # A handler that raises (latitude 214 degrees fails validation) is logged; the loop goes on.
    c.send(
        mavlink2.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mavlink2.MAV_FRAME_GLOBAL_INT, POSITION_ONLY_MASK, 2_140_000_000, 0, 10.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    assert wait_until(lambda: sim.vehicle(1).events.handler_errors == 1, 1.0)
    assert c.arm().result == ACCEPTED
    assert "DEBUG" in sim.vehicle(1)._warned


def test_commands_for_another_system_are_ignored(sim_factory) -> None:
    sim, (c,) = sim_factory()
    c.pump(0.3)
    assert c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=7, timeout_s=0.5) is None
    assert not sim.truth(1).armed


def test_mode_names_round_trip() -> None:
    assert Px4Mode.from_custom_mode(OFFBOARD.custom_mode) == OFFBOARD
    assert HOLD.name == "AUTO.LOITER"
    assert OFFBOARD.custom_mode == 6 << 16


def test_signing_key_rejects_unsigned_and_wrongly_signed_commands(sim_factory) -> None:
    from dataclasses import replace as dc_replace

    from sitl.link import signing_timestamp_now

    key = bytes(range(32))
    sim, (c,) = sim_factory()
    sim.stop()  # restart the same ports with a keyed vehicle
    m = sim.simulator.manifest
    keyed = dc_replace(m, vehicles=(dc_replace(m.vehicles[0], signing_key_hex=key.hex()),))
    from sitl.simulator import SimulatorHandle

    with SimulatorHandle(keyed) as signed_sim:
        c.vehicle_addr = ("127.0.0.1", signed_sim.bound_port(1))
        c.pump(0.2)
        arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
        assert c.command(arm, 1.0, timeout_s=0.5) is None  # unsigned: dropped and counted, no ACK
        assert signed_sim.link(1).counters.unsigned_rejected_in >= 1
        c.mav.signing.secret_key = bytes(32)  # the wrong key
        c.mav.signing.sign_outgoing = True
        c.mav.signing.timestamp = signing_timestamp_now()
        assert c.command(arm, 1.0, timeout_s=0.5) is None
        assert signed_sim.link(1).counters.unsigned_rejected_in >= 2
        c.mav.signing.secret_key = key
        ack = c.arm()
        assert ack is not None and ack.result == ACCEPTED
        assert signed_sim.truth(1).armed
        # What the vehicle sends is signed too (incompat flag MAVLINK_IFLAG_SIGNED).
        assert ack.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED
