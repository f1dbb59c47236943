"""Conformance (a): MAVSDK 4.x (the native binding over libcmavsdk) flies the simulator.

Connect, wait for health all ok, set the takeoff altitude (a PARAM_SET), arm, take off, start
offboard with `set_velocity_ned`, fly a 3 m square at 2 m/s, stop offboard, land, disarm.
Positions read through MAVSDK telemetry and the simulator's ground truth both match the
commanded motion within `LEG_TOL_M` (one telemetry period at 2 m/s plus scheduling jitter).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from sitl.geodesy import GeodeticPoint  # noqa: E402
from sitl.manifest import manifest_for_count  # noqa: E402
from sitl.simulator import SimulatorHandle  # noqa: E402

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
SPEED_M_S = 2.0
SIDE_M = 3.0
TAKEOFF_ALT_M = 2.0
#: Quicker vertical legs than PX4's defaults, to keep the test short (set in the manifest).
QUICK_PARAMS = {"COM_DISARM_LAND": 1.0, "MPC_LAND_SPEED": 1.5, "MPC_TKO_SPEED": 2.5, "MPC_Z_VEL_MAX_DN": 3.0}
#: Commanded-vs-flown tolerance per corner: setpoint timing jitter (~50 ms at 2 m/s) and one
#: 10 Hz telemetry period of staleness in what MAVSDK reports.
LEG_TOL_M = 0.35
#: MAVSDK's reported position vs ground truth read at the same moment (telemetry age).
REPORT_TOL_M = 0.3


def _perfect_follower(manifest):
    """The simulator's "first_order" velocity model with no lag: this test checks the client's
    commands and conversions corner by corner against a perfect follower; PX4's own velocity
    response (which misses such corners by metres) is checked in tests/conformance."""
    return replace(manifest, vehicles=tuple(replace(v, velocity_model="first_order") for v in manifest.vehicles))


def _wait(predicate, timeout_s: float, what: str) -> None:
    t0 = time.monotonic()
    end = t0 + timeout_s
    while time.monotonic() < end:
        if predicate():
            print(f"{what}: {time.monotonic() - t0:.2f} s")
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _ned(tel: Telemetry) -> tuple[float, float, float]:
    p = tel.position_velocity_ned().position
    return (p.north_m, p.east_m, p.down_m)


def test_mavsdk_flies_a_square_in_offboard(free_udp_base_port) -> None:
    port = free_udp_base_port(1)
    manifest = _perfect_follower(
        replace(manifest_for_count(1, HOME, base_port=port, params=QUICK_PARAMS), gcs_port=None)
    )
    with SimulatorHandle(manifest) as sim:
        drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            drone.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = drone.first_autopilot(5.0)
            assert system is not None, "MAVSDK found no autopilot"
            tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
            _wait(tel.health_all_ok, 10.0, "health all ok")
            health = tel.health()
            assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable

            action.set_takeoff_altitude(TAKEOFF_ALT_M)
            assert action.get_takeoff_altitude() == pytest.approx(TAKEOFF_ALT_M)
            assert sim.vehicle(1).params["MIS_TAKEOFF_ALT"] == pytest.approx(TAKEOFF_ALT_M)
            action.arm()
            _wait(tel.armed, 3.0, "armed")
            action.takeoff()
            _wait(
                lambda: tel.in_air() and tel.position().relative_altitude_m > TAKEOFF_ALT_M - 0.35,
                15.0,
                "takeoff altitude",
            )  # PX4: off the ground ~4.3 s after the command, Hold 0.3 m short
            _wait(lambda: tel.flight_mode() == FlightMode.HOLD, 3.0, "hold after takeoff")

            # MAVSDK's usual flow: one setpoint, then start (PX4 checks the last setpoint's age).
            offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            offboard.start()
            _wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "offboard")

            start = sim.truth(1).pos_ned_m
            corner = start
            leg_s = SIDE_M / SPEED_M_S
            for vn, ve in ((SPEED_M_S, 0.0), (0.0, SPEED_M_S), (-SPEED_M_S, 0.0), (0.0, -SPEED_M_S)):
                t0 = time.monotonic()
                offboard.set_velocity_ned(VelocityNedYaw(vn, ve, 0.0, 0.0))
                time.sleep(leg_s)
                offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                flown_s = time.monotonic() - t0
                time.sleep(0.4)  # settle, and let a fresh LOCAL_POSITION_NED reach MAVSDK
                expected = (corner[0] + vn * flown_s, corner[1] + ve * flown_s, corner[2])
                truth = sim.truth(1).pos_ned_m
                reported = _ned(tel)
                assert math.dist(truth, expected) < LEG_TOL_M, (truth, expected)
                assert math.dist(reported, truth) < REPORT_TOL_M, (reported, truth)
                corner = truth
            # The square closes on itself.
            assert math.dist(sim.truth(1).pos_ned_m, start) < 2 * LEG_TOL_M
            gp = tel.position()
            assert gp.absolute_altitude_m == pytest.approx(HOME.alt_amsl_m - sim.truth(1).pos_ned_m[2], abs=0.1)

            offboard.stop()
            _wait(lambda: tel.flight_mode() == FlightMode.HOLD, 3.0, "hold after offboard stop")
            action.land()
            _wait(lambda: not tel.in_air(), 10.0, "landed")
            assert sim.truth(1).landed
            try:
                action.disarm()
            except mavsdk.plugins.action.ActionError:
                pass  # may already be disarmed by COM_DISARM_LAND; checked below
            _wait(lambda: not tel.armed(), 3.0, "disarmed")
            assert not sim.truth(1).armed
            assert sim.vehicle(1).events.handler_errors == 0
        finally:
            drone.destroy()
