"""Several vehicles on one `udpin:` endpoint (`bridge.mavlink.shared_port`), on real UDP sockets:
each link gets its own system id's frames and answers its own vehicle only, a system id the
mission does not name is counted and said once, bytes that are no frame are counted, and two
vehicles configured with one system id are told (`VehicleLink.second_sender`), whether they
speak from two addresses or from one (a router)."""

from __future__ import annotations

import logging
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink import codecs
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.shared_port import SharedUdpPort, split_frames


class _Vehicle:
    """A vehicle's socket with pymavlink's codec, sending as `system_id` to the endpoint."""

    def __init__(self, system_id: int, endpoint: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.endpoint = endpoint
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=1)

    def send(self, msg: object) -> bytes:
        frame = _pack(self.mav, msg)
        self.sock.sendto(frame, self.endpoint)
        return frame

    def heartbeat(self) -> bytes:
        return self.send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))

    def received(self) -> list[object]:
        parser = mavlink2.MAVLink(None)
        got = []
        while True:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, socket.timeout):
                return got
            got += parser.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


def _pack(mav: mavlink2.MAVLink, msg: object) -> bytes:
    """One frame, the sequence number advanced as pymavlink's `send` does."""
    frame = bytes(msg.pack(mav))  # type: ignore[attr-defined]
    mav.seq = (mav.seq + 1) % 256
    return frame


def _wait(pred, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def endpoint(free_udp_base_port):
    port = free_udp_base_port(1)
    return f"udpin:127.0.0.1:{port}", ("127.0.0.1", port)


def test_split_frames_cuts_mavlink_1_2_signed_and_junk_apart() -> None:
    v2 = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    hb = bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(v2))
    signed = bytearray(hb)
    signed[2] |= 0x01  # signature flag: 13 bytes follow the checksum
    signed += bytes(13)
    v1 = bytes([0xFE, 2, 0, 9, 1, 0, 0xAA, 0xBB, 0x01, 0x02])  # len 2, system id 9, message id 0
    frames = split_frames(b"xx" + hb + bytes(signed) + v1 + b"\x00")
    assert [(s, m, len(f)) for s, m, f in frames] == [
        (-1, -1, 2),
        (7, 0, len(hb)),
        (7, 0, len(hb) + 13),
        (9, 0, 10),
        (-1, -1, 1),
    ]


def test_each_vehicle_gets_its_own_frames_and_is_answered_alone(endpoint, caplog) -> None:
    url, addr = endpoint
    port = SharedUdpPort(url)
    links = [VehicleLink(f"v{i}", url, system_id=i, shared=port) for i in (1, 2)]
    vehicles = [_Vehicle(i, addr) for i in (1, 2)]
    stranger = _Vehicle(9, addr)
    try:
        for link in links:
            link.open()
        assert all(link.reading() for link in links)
        with caplog.at_level(logging.WARNING, logger="bridge.mavlink.shared_port"):
            for _ in range(3):
                for v in (*vehicles, stranger):
                    v.heartbeat()
                vehicles[1].send(mavlink2.MAVLink_statustext_message(6, b"only for v2"))
            assert _wait(lambda: all(link.stats.received_by_type["HEARTBEAT"] == 3 for link in links))
            assert _wait(lambda: links[1].stats.received_by_type["STATUSTEXT"] == 3)
            assert _wait(lambda: port.unknown_by_system[9] == 3)
        assert [link.stats.received_by_type["STATUSTEXT"] for link in links] == [0, 3]
        assert all(link.stats.foreign_system == 0 for link in links)  # routed, never offered
        assert sum("system id 9 sends heartbeats" in r.getMessage() for r in caplog.records) == 1  # said once
        links[0].send_command_long(codecs.CommandLong.of(codecs.MavCmd.COMPONENT_ARM_DISARM, 1))
        got = vehicles[0].received()
        assert [m.get_type() for m in got] == ["COMMAND_LONG"] and got[0].target_system == 1  # type: ignore[attr-defined]
        assert vehicles[1].received() == [] and stranger.received() == []
        stranger.sock.sendto(b"\x00not mavlink", addr)
        assert _wait(lambda: port.bad_bytes == 12)
        assert all(link.second_sender() is None for link in links)
    finally:
        for link in links:
            link.close()
        for v in (*vehicles, stranger):
            v.close()
    assert not port.serving()


def test_a_second_link_with_the_same_system_id_is_refused(endpoint) -> None:
    url, _ = endpoint
    port = SharedUdpPort(url)
    first = VehicleLink("a", url, system_id=3, shared=port).open()
    try:
        with pytest.raises(ValueError, match="system id 3 is already a's"):
            VehicleLink("b", url, system_id=3, shared=port).open()
    finally:
        first.close()


def test_two_vehicles_with_one_system_id_from_two_addresses_are_told(endpoint) -> None:
    url, addr = endpoint
    port = SharedUdpPort(url)
    link = VehicleLink("v3", url, system_id=3, shared=port).open()
    twins = [_Vehicle(3, addr), _Vehicle(3, addr)]
    try:
        for _ in range(10):
            for v in twins:
                v.heartbeat()
            time.sleep(0.01)
        assert _wait(lambda: link.stats.foreign_address >= 5)
        why = link.second_sender()
        assert why is not None and "sent from two places" in why and "system id 3" in why
        first, second = (t.sock.getsockname()[1] for t in twins)
        assert f":{first} (taken)" in why and f":{second} (" in why
    finally:
        link.close()
        for v in twins:
            v.close()


def test_two_vehicles_with_one_system_id_behind_one_router_are_told(endpoint) -> None:
    """A router forwards both from its own address: their sequence numbers interleave."""
    url, addr = endpoint
    port = SharedUdpPort(url)
    link = VehicleLink("v3", url, system_id=3, shared=port).open()
    router = _Vehicle(3, addr)
    other = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    other.seq = 128  # the other vehicle booted at another time
    try:
        for _ in range(20):
            router.heartbeat()
            router.sock.sendto(_pack(other, mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), addr)
        assert _wait(lambda: link.stats.received == 40)
        why = link.second_sender()
        assert why is not None and "sequence numbers interleave" in why
    finally:
        link.close()
        router.close()


def test_one_vehicle_losing_frames_is_not_two(endpoint) -> None:
    url, addr = endpoint
    port = SharedUdpPort(url)
    link = VehicleLink("v4", url, system_id=4, shared=port).open()
    vehicle = _Vehicle(4, addr)
    try:
        for k in range(60):
            frame = _pack(vehicle.mav, mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
            if k % 3:  # a third lost on the way
                vehicle.sock.sendto(frame, addr)
        assert _wait(lambda: link.stats.received == 40)
        assert link.stats.sequence_lost == 19 and link.second_sender() is None  # the first loss is unseen
    finally:
        link.close()
        vehicle.close()
