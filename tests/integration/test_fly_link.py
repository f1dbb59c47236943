"""The link module on real UDP sockets with a scripted peer (no simulator): dispatch, filtering
by system id, corrupt frames, command acks with bounded retries, steady setpoint streaming."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.errors import CommandRejectedError, LinkTimeoutError
from bridge.mavlink import codecs
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.streamer import SetpointStreamer


class FakeVehicle:
    """A scripted peer: sends from `system_id` to the link's port, answers commands per `acks`."""

    def __init__(self, port: int, *, system_id: int = 1, acks: list[int | None] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = port
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.acks = list(acks or [])
        self.received: list[mavlink.MAVLink_message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def send(self, msg: mavlink.MAVLink_message, *, mav: mavlink.MAVLink | None = None) -> None:
        self.sock.sendto(msg.pack(mav or self.mav), ("127.0.0.1", self.port))

    def heartbeat(self, *, system_id: int | None = None) -> None:
        mav = self.mav if system_id is None else mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.send(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3), mav=mav)

    def start(self) -> FakeVehicle:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, OSError):
                continue
            for msg in self.parser.parse_buffer(data) or []:
                self.received.append(msg)
                if msg.get_type() == "COMMAND_LONG" and self.acks:
                    result = self.acks.pop(0)
                    if result is not None:
                        self.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190))


@pytest.fixture
def link_and_vehicle(free_udp_base_port):
    port = free_udp_base_port(1)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=1).open()
    vehicle = FakeVehicle(port).start()
    vehicle.heartbeat()  # the link learns where to send
    link.wait_for("heartbeat", timeout_s=2.0)
    yield link, vehicle
    vehicle.stop()
    link.close()


def test_messages_from_other_system_ids_and_garbage_are_counted_and_ignored(link_and_vehicle) -> None:
    link, vehicle = link_and_vehicle
    before = link.latest("heartbeat")
    vehicle.heartbeat(system_id=99)  # spoofed: another system on our link
    vehicle.sock.sendto(b"\xfd\x09garbage-not-mavlink\x00\x01", ("127.0.0.1", vehicle.port))
    gp = mavlink.MAVLink_global_position_int_message(1000, 473977420, 85455940, 488000, 10000, 0, 0, 0, 0)
    # pymavlink parses UDP as a byte stream, so a corrupt datagram may swallow the frame after
    # it; the link must survive and take the next ones.
    for _ in range(20):
        vehicle.send(gp)
        if link.latest("global") is not None:
            break
        time.sleep(0.05)
    got = link.wait_for("global", timeout_s=2.0)
    assert got.value.lat_deg == pytest.approx(47.397742)
    assert link.stats.foreign_system == 1
    assert link.stats.bad_data >= 1
    assert link.latest("heartbeat").value.system_id == 1 and link.latest("heartbeat") == before


def test_command_is_retried_when_unanswered_then_acked(link_and_vehicle) -> None:
    link, vehicle = link_and_vehicle
    vehicle.acks = [None, mavlink.MAV_RESULT_ACCEPTED]  # the first try is lost
    ack = link.command_checked(codecs.CommandLong.of(codecs.MavCmd.COMPONENT_ARM_DISARM, 1.0), timeout_s=0.3, retries=2)
    assert ack.result == codecs.MavResult.ACCEPTED
    assert link.stats.command_retries == 1
    sent = [m for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in sent] == [0, 1]  # the protocol's retry counter


def test_command_gives_up_after_bounded_retries(link_and_vehicle) -> None:
    link, vehicle = link_and_vehicle
    t0 = time.monotonic()
    with pytest.raises(LinkTimeoutError):
        link.command(codecs.CommandLong.of(codecs.MavCmd.NAV_LAND), timeout_s=0.2, retries=2)
    assert time.monotonic() - t0 >= 0.55  # three tries of 0.2 s each, never fewer
    assert sum(m.get_type() == "COMMAND_LONG" for m in vehicle.received) == 3


def test_denied_command_raises_naming_vehicle_and_result(link_and_vehicle) -> None:
    link, vehicle = link_and_vehicle
    vehicle.acks = [mavlink.MAV_RESULT_DENIED]
    with pytest.raises(CommandRejectedError, match="v1 refused arm: DENIED"):
        link.command_checked(
            codecs.CommandLong.of(codecs.MavCmd.COMPONENT_ARM_DISARM, 1.0), timeout_s=0.5, retries=0, what="arm"
        )


def test_streamer_sends_velocity_setpoints_at_the_rate_and_heartbeats(link_and_vehicle) -> None:
    link, vehicle = link_and_vehicle
    link.set_stream_setpoint(codecs.velocity_setpoint(np.array([1.0, -1.0, 0.0]), target_system=1))
    streamer = SetpointStreamer([link], rate_hz=20.0).start()
    time.sleep(1.05)
    streamer.stop()
    setpoints = [m for m in vehicle.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    heartbeats = [m for m in vehicle.received if m.get_type() == "HEARTBEAT"]
    # 20 Hz for ~1 s: well above PX4's 2 Hz even on a busy machine, and never a burst.
    assert 8 <= len(setpoints) <= 23
    assert all(m.type_mask == 3527 and m.coordinate_frame == 1 and m.vx == 1.0 for m in setpoints)
    assert heartbeats and heartbeats[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER


def _local_mission(tmp_path, base_port: int):
    from bridge.flight.controller import swarm_mission_from_plan
    from bridge.mission import load_and_resolve
    from tests.integration.test_fly_mission_files import mission_variant

    plan = load_and_resolve(mission_variant(tmp_path, base_port))
    return swarm_mission_from_plan(plan, "S1")


def test_fly_names_every_vehicle_that_never_answers(tmp_path, free_udp_base_port) -> None:
    from bridge.flight.controller import FlightSettings, SwarmFlight

    mission = _local_mission(tmp_path, free_udp_base_port(8))
    flight = SwarmFlight(mission, settings=FlightSettings(heartbeat_timeout_s=0.5))
    with pytest.raises(LinkTimeoutError, match="S1-0.*S1-1.*S1-2.*S1-3"):
        flight.run()
    assert all(stats["commands_sent"] == 0 for stats in flight.report.links.values())


def test_fly_refuses_an_autopilot_it_has_no_strategy_for_before_commanding_anything(
    tmp_path, free_udp_base_port
) -> None:
    from bridge.errors import PreflightError
    from bridge.flight.controller import FlightSettings, SwarmFlight

    base = free_udp_base_port(8)
    mission = _local_mission(tmp_path, base)
    fakes = [FakeVehicle(base + i, system_id=i + 1).start() for i in range(4)]
    generic = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_GENERIC, 1, 0, 3, 3)
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.1):
            for i, fake in enumerate(fakes):
                if i == 2:
                    fake.send(generic)
                else:
                    fake.heartbeat()

    threading.Thread(target=beat, daemon=True).start()
    try:
        flight = SwarmFlight(mission, settings=FlightSettings(heartbeat_timeout_s=3.0))
        with pytest.raises(PreflightError, match="S1-2: autopilot is MAV_AUTOPILOT_GENERIC, not PX4 or ArduPilot"):
            flight.run()
    finally:
        stop.set()
        for fake in fakes:
            fake.stop()
    assert not any(m.get_type() == "COMMAND_LONG" for fake in fakes for m in fake.received)


def test_a_udp_port_already_listened_on_is_refused(free_udp_base_port) -> None:
    from bridge.errors import ConfigError

    port = free_udp_base_port(1)
    first = VehicleLink("a", f"udpin:127.0.0.1:{port}", system_id=1).open()
    try:
        with pytest.raises(ConfigError, match=f"UDP port {port} is already in use"):
            VehicleLink("b", f"udpin:127.0.0.1:{port}", system_id=1).open()
    finally:
        first.close()
