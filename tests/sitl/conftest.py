"""Helpers for the simulator tests: a started simulator on free ports and a raw MAVLink client.

The client is a plain UDP socket on 127.0.0.1 with pymavlink's codec, so the tests see exactly
the datagrams the simulator sends (every message with its receive time).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.geodesy import GeodeticPoint
from sitl.manifest import Faults, Manifest, manifest_for_count
from sitl.simulator import SimulatorHandle

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
#: Quick takeoffs and landings so the flight tests stay short (PX4 parameter overrides).
FAST_PARAMS = {
    "MIS_TAKEOFF_ALT": 1.5,
    "MPC_TKO_SPEED": 3.0,
    "MPC_LAND_SPEED": 1.5,
    "MPC_Z_VEL_MAX_DN": 3.0,
    "COM_DISARM_LAND": 0.5,
    "RTL_RETURN_ALT": 2.0,
}
#: PX4 type_mask for a velocity-only setpoint (ignore position, acceleration, yaw rate).
VELOCITY_ONLY_MASK = 0b0000_1101_1100_0111
POSITION_ONLY_MASK = 0b0000_1101_1111_1000


class Client:
    """A ground-station-like MAVLink endpoint listening where the vehicle sends."""

    def __init__(self, port: int, *, system_id: int = 255, component_id: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink2.MAVLink(None, system_id, component_id)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.vehicle_addr: tuple[str, int] | None = None
        self.received: list[tuple[float, mavlink2.MAVLink_message]] = []
        self._backlog: list[mavlink2.MAVLink_message] = []  # rest of a batch after a match

    def close(self) -> None:
        self.sock.close()

    def pump(self, duration_s: float) -> list[tuple[float, mavlink2.MAVLink_message]]:
        """Receive for `duration_s`; returns (monotonic receive time, message) pairs.

        Drops what `wait_for` had kept back: the caller has moved on."""
        self._backlog = []
        return self._pump(duration_s)

    def _pump(self, duration_s: float) -> list[tuple[float, mavlink2.MAVLink_message]]:
        got = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, socket.timeout):
                continue
            now = time.monotonic()
            self.vehicle_addr = addr
            for msg in self.parser.parse_buffer(data) or []:
                if not isinstance(msg, mavlink2.MAVLink_bad_data):
                    got.append((now, msg))
        self.received.extend(got)
        return got

    def wait_for(
        self, msg_type: str, timeout_s: float = 3.0, predicate: Callable[[mavlink2.MAVLink_message], bool] | None = None
    ):
        """The first message of `msg_type` (matching `predicate`) within `timeout_s`, or None.

        Messages after the match in the same batch are kept for the next call."""

        def match(msg: mavlink2.MAVLink_message) -> bool:
            return msg.get_type() == msg_type and (predicate is None or predicate(msg))

        backlog, self._backlog = self._backlog, []
        for i, msg in enumerate(backlog):
            if match(msg):
                self._backlog = backlog[i + 1 :]
                return msg
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            batch = [m for _, m in self._pump(0.05)]
            for i, msg in enumerate(batch):
                if match(msg):
                    self._backlog = batch[i + 1 :]
                    return msg
        return None

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        if self.vehicle_addr is None:
            self.pump(1.5)
        assert self.vehicle_addr is not None, "no datagram from the vehicle yet"
        self.sock.sendto(msg.pack(self.mav), self.vehicle_addr)

    def command(self, command: int, *params: float, target: int = 1, timeout_s: float = 2.0):
        """Send COMMAND_LONG and return its COMMAND_ACK (or None)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink2.MAVLink_command_long_message(target, 1, command, 0, *p))
        return self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)

    def velocity(self, vn: float, ve: float, vd: float, *, target: int = 1) -> None:
        self.last_setpoint_sent_s = time.monotonic()
        self.send(
            mavlink2.MAVLink_set_position_target_local_ned_message(
                0,
                target,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                VELOCITY_ONLY_MASK,
                0.0,
                0.0,
                0.0,
                vn,
                ve,
                vd,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )

    def stream_velocity(
        self, vn: float, ve: float, vd: float, duration_s: float, *, rate_hz: float = 20.0, target: int = 1
    ) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.velocity(vn, ve, vd, target=target)
            self.pump(1.0 / rate_hz)

    def set_mode(self, main: int, sub: int = 0, target: int = 1):
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub), target=target)

    def arm(self, target: int = 1):
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=target)

    def takeoff(self, target: int = 1):
        return self.command(
            mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, target=target
        )


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


@pytest.fixture
def sim_factory(free_udp_base_port) -> Iterator[Callable[..., tuple[SimulatorHandle, list[Client]]]]:
    """`sim, clients = sim_factory(n, faults=..., **manifest_fields)`: started, stopped after."""
    started: list[tuple[SimulatorHandle, list[Client]]] = []

    def make(
        count: int = 1,
        *,
        faults: Faults | None = None,
        spacing_m: float = 5.0,
        gcs: bool = False,
        params: dict[str, float] | None = None,
        **fields,
    ) -> tuple[SimulatorHandle, list[Client]]:
        base = free_udp_base_port(count + 1)
        manifest: Manifest = manifest_for_count(
            count,
            HOME,
            spacing_m=spacing_m,
            base_port=base,
            faults=faults,
            params=FAST_PARAMS if params is None else params,
        )
        manifest = replace(manifest, gcs_port=base + count if gcs else None, **fields)
        clients = [Client(base + i) for i in range(count)]
        handle = SimulatorHandle(manifest).start()
        for i, c in enumerate(clients):
            c.vehicle_addr = ("127.0.0.1", handle.bound_port(i + 1))
        started.append((handle, clients))
        return handle, clients

    yield make
    for handle, clients in started:
        handle.stop()
        for c in clients:
            c.close()


def fly_to_hold(client: Client, sim: SimulatorHandle, *, system_id: int = 1) -> None:
    """Arm, take off (MIS_TAKEOFF_ALT), wait for Hold in the air (PX4's takeoff leaves the ground
    about 4.3 s after the command and hands over to Hold some 3 s later)."""
    assert client.arm(system_id).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.takeoff(system_id).result == mavlink2.MAV_RESULT_ACCEPTED
    assert wait_until(lambda: sim.truth(system_id).mode == "AUTO.LOITER" and not sim.truth(system_id).landed, 15.0)
