"""Conformance (b): the same square mission through plain pymavlink (`mavutil`), as a GCS would.

Wait for a heartbeat and a healthy SYS_STATUS, arm, take off (MAV_CMD_NAV_TAKEOFF), stream
velocity setpoints (SET_POSITION_TARGET_LOCAL_NED, velocity-only type_mask) at 20 Hz, switch to
OFFBOARD with MAV_CMD_DO_SET_MODE, fly a 3 m square at 2 m/s, switch to Hold, land, disarm.
LOCAL_POSITION_NED as received and the ground truth both match the commanded motion.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from pymavlink import mavutil

from sitl.geodesy import GeodeticPoint
from sitl.manifest import manifest_for_count
from sitl.px4 import HOLD, OFFBOARD
from sitl.simulator import SimulatorHandle

HOME = GeodeticPoint(-35.363262, 149.165237, 584.0)  # the southern and eastern hemispheres too
SPEED_M_S = 2.0
SIDE_M = 3.0
SETPOINT_RATE_HZ = 20.0
LEG_TOL_M = 0.3
REPORT_TOL_M = 0.3
QUICK_PARAMS = {
    "COM_DISARM_LAND": 1.0,
    "MPC_LAND_SPEED": 1.5,
    "MPC_TKO_SPEED": 2.5,
    "MPC_Z_VEL_MAX_DN": 3.0,
    "MIS_TAKEOFF_ALT": 2.0,
}
VELOCITY_ONLY = (
    mavutil.mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavutil.mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


class Gcs:
    """A minimal pymavlink ground station: commands with ACKs, a setpoint stream, telemetry."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        self.last: dict[str, object] = {}

    def close(self) -> None:
        self.conn.close()

    def drain(self, duration_s: float = 0.0):
        end = time.monotonic() + duration_s
        while True:
            msg = self.conn.recv_match(blocking=duration_s > 0, timeout=0.02)
            if msg is not None:
                self.last[msg.get_type()] = msg
            elif time.monotonic() >= end:
                return

    def command(self, command: int, *params: float, timeout_s: float = 2.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component, command, 0, *p)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if ack is not None and ack.command == command:
                return ack.result
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def velocity(self, vn: float, ve: float, vd: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0,
            self.conn.target_system,
            self.conn.target_component,
            mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY,
            0,
            0,
            0,
            vn,
            ve,
            vd,
            0,
            0,
            0,
            0,
            0,
        )

    def stream(self, vn: float, ve: float, vd: float, duration_s: float) -> float:
        """Stream one velocity for `duration_s`; returns the time actually spent (s)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration_s:
            self.velocity(vn, ve, vd)
            self.drain(1.0 / SETPOINT_RATE_HZ)
        return time.monotonic() - t0


def _perfect_follower(manifest):
    """The simulator's "first_order" velocity model with no lag: this test checks the client's
    commands and conversions corner by corner against a perfect follower; PX4's own velocity
    response (which misses such corners by metres) is checked in tests/conformance."""
    return replace(manifest, vehicles=tuple(replace(v, velocity_model="first_order") for v in manifest.vehicles))


def _wait(predicate, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_pymavlink_flies_a_square_in_offboard(free_udp_base_port) -> None:
    port = free_udp_base_port(1)
    manifest = _perfect_follower(
        replace(manifest_for_count(1, HOME, base_port=port, params=QUICK_PARAMS), gcs_port=None)
    )
    ml = mavutil.mavlink
    with SimulatorHandle(manifest) as sim:
        gcs = Gcs(port)
        try:
            hb = gcs.conn.wait_heartbeat(timeout=5)
            assert hb is not None and hb.autopilot == ml.MAV_AUTOPILOT_PX4
            status = gcs.conn.recv_match(type="SYS_STATUS", blocking=True, timeout=3)
            assert status.onboard_control_sensors_health & ml.MAV_SYS_STATUS_PREARM_CHECK

            assert gcs.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED
            assert (
                gcs.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME.alt_amsl_m + 2.0)
                == ml.MAV_RESULT_ACCEPTED
            )
            _wait(lambda: sim.truth(1).mode == HOLD.name, 15.0, "hold after takeoff")  # PX4's ~4.3 s delay
            # PX4 hands over to Hold short of the altitude and holds about there (0.2-0.3 m).
            _wait(lambda: abs(-sim.truth(1).pos_ned_m[2] - 2.0) <= 0.35, 5.0, "takeoff altitude")

            gcs.stream(0, 0, 0, 0.1)  # one setpoint within COM_OF_LOSS_T is enough (PX4 v1.17)
            assert (
                gcs.command(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD.main)
                == ml.MAV_RESULT_ACCEPTED
            )
            start = corner = sim.truth(1).pos_ned_m
            for vn, ve in ((SPEED_M_S, 0.0), (0.0, -SPEED_M_S), (-SPEED_M_S, 0.0), (0.0, SPEED_M_S)):
                flown_s = gcs.stream(vn, ve, 0.0, SIDE_M / SPEED_M_S)
                gcs.stream(0, 0, 0, 0.3)
                expected = (corner[0] + vn * flown_s, corner[1] + ve * flown_s, corner[2])
                truth = sim.truth(1).pos_ned_m
                lpn = gcs.last["LOCAL_POSITION_NED"]
                assert math.dist(truth, expected) < LEG_TOL_M, (truth, expected)
                assert math.dist((lpn.x, lpn.y, lpn.z), truth) < REPORT_TOL_M
                corner = truth
            assert math.dist(sim.truth(1).pos_ned_m, start) < 2 * LEG_TOL_M
            # Read at once: the stream has stopped, and waiting for the next 1 Hz heartbeat can
            # outlast COM_OF_LOSS_T (1 s), after which PX4's default failsafe returns.
            assert sim.truth(1).mode == OFFBOARD.name

            assert (
                gcs.command(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD.main, HOLD.sub)
                == ml.MAV_RESULT_ACCEPTED
            )
            assert gcs.command(ml.MAV_CMD_NAV_LAND) == ml.MAV_RESULT_ACCEPTED
            _wait(lambda: sim.truth(1).landed, 6.0, "landed")
            ext = gcs.conn.recv_match(
                type="EXTENDED_SYS_STATE",
                blocking=True,
                timeout=2,
                condition=f"EXTENDED_SYS_STATE.landed_state=={ml.MAV_LANDED_STATE_ON_GROUND}",
            )
            assert ext is not None
            assert gcs.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ml.MAV_RESULT_ACCEPTED
            assert not sim.truth(1).armed
        finally:
            gcs.close()
