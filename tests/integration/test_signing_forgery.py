"""Forged MAVLink 2 signatures must not jam a signed link: real pymavlink frames over real UDP.

A `VehicleLink` requiring signatures listens on 127.0.0.1. The "vehicle" is a pymavlink encoder
holding the mission key (system 1, component 1) sending from its own socket; the forger is a
second pymavlink encoder with the same ids but a wrong key, on another socket, whose frames carry
whatever timestamp and link id it likes. pymavlink (2.4.50) writes a stream's timestamp into its
table before it checks the signature, so on the link as it was one forged frame stamped 2^48-1
made every later genuine frame from that vehicle "old" and rejected (50 of 50 here); 256 of them,
one per link id, deafened the link to a vehicle before it spoke; 4,096 forged streams left 4,096
table entries. These tests fail on that link and pass when the signature is checked first.

Every burst waits until the link has read what was sent (its counters), so nothing is lost on
the loopback and every count is exact.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.link import VehicleLink
from bridge.mavlink.signing import MAX_SIGNING_STREAMS, SIGNING_TICKS_PER_S, LinkSigning, SigningKey, signing_timestamp

KEY = bytes.fromhex("3c" * 16 + "e1" * 16)
WRONG_KEY = bytes(32)
#: The largest timestamp a 48-bit signature block can carry.
MAX_TIMESTAMP = 2**48 - 1
#: Genuine latitude (deg e7) and the forger's: a forged position taken would show at once.
GENUINE_LAT_E7 = 473_977_420
FORGED_LAT_E7 = 9_000_000
#: How long a burst may take to be read by the link.
DRAIN_TIMEOUT_S = 10.0
#: Frames sent before waiting for the link to read them (well under a socket buffer's worth).
BURST_FRAMES = 128


class Sender:
    """A pymavlink encoder on its own UDP socket, signing with `key` (frames built by pymavlink)."""

    def __init__(self, port: int, key: bytes, *, system_id: int = 1, component_id: int = 1) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav: Any = mavlink2.MAVLink(None, system_id, component_id)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = 0
        self.mav.signing.timestamp = signing_timestamp()

    def frame(self, msg: Any, *, timestamp: int | None = None, link_id: int | None = None) -> bytes:
        """`msg` packed and signed; `timestamp`/`link_id` override the encoder's for this frame."""
        if timestamp is not None:
            self.mav.signing.timestamp = timestamp
        if link_id is not None:
            self.mav.signing.link_id = link_id
        if self.mav.signing.timestamp >= MAX_TIMESTAMP + 1:  # 48 bits: pymavlink would wrap to 0
            self.mav.signing.timestamp = MAX_TIMESTAMP
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def send(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.addr)

    def heartbeat(self, **kw: Any) -> bytes:
        return self.frame(self.mav.heartbeat_encode(2, 3, 129, 0, 4), **kw)

    def position(self, lat_e7: int, **kw: Any) -> bytes:
        return self.frame(self.mav.global_position_int_encode(1000, lat_e7, 85_455_940, 488_000, 0, 0, 0, 0, 0), **kw)

    def close(self) -> None:
        self.sock.close()


def wait_until(predicate: Callable[[], bool], *, what: str, timeout_s: float = DRAIN_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def seen(link: VehicleLink) -> int:
    """Messages the link has read and judged: accepted or refused by signing."""
    return link.stats.received + link.stats.signing_rejected


def send_all(link: VehicleLink, sender: Sender, frames: list[bytes]) -> None:
    """Send every frame, a burst at a time, waiting until the link has read each burst."""
    for start in range(0, len(frames), BURST_FRAMES):
        burst = frames[start : start + BURST_FRAMES]
        target = seen(link) + len(burst)
        for buf in burst:
            sender.send(buf)
        wait_until(lambda: seen(link) >= target, what=f"the link to read {target} messages")


@pytest.fixture
def signed_link(free_udp_base_port: Callable[[int], int]) -> Iterator[tuple[VehicleLink, Sender, Sender]]:
    port = free_udp_base_port(1)
    link = VehicleLink(
        "v1", f"udpin:127.0.0.1:{port}", system_id=1, signing=LinkSigning(SigningKey(KEY), require=True)
    ).open()
    vehicle, forger = Sender(port, KEY), Sender(port, WRONG_KEY)
    try:
        yield link, vehicle, forger
    finally:
        vehicle.close()
        forger.close()
        link.close()


def genuine_positions(link: VehicleLink) -> int:
    assert link.stats.received_by_type is not None
    return link.stats.received_by_type["GLOBAL_POSITION_INT"]


def assert_no_forged_position(link: VehicleLink) -> None:
    latest = link.latest("global")
    assert latest is not None and abs(latest.value.lat_deg - GENUINE_LAT_E7 * 1e-7) < 1e-6


def test_one_forged_frame_stamped_2_pow_48_does_not_silence_the_vehicle(signed_link) -> None:
    link, vehicle, forger = signed_link
    send_all(link, vehicle, [vehicle.heartbeat(), vehicle.position(GENUINE_LAT_E7)])
    send_all(link, forger, [forger.position(FORGED_LAT_E7, timestamp=MAX_TIMESTAMP)])
    send_all(link, vehicle, [vehicle.position(GENUINE_LAT_E7) for _ in range(50)])
    # Every genuine frame taken (was 1 of 51: the 50 after the forged one were "old"); the
    # forged one refused and counted as forged, not as unsigned.
    assert genuine_positions(link) == 51
    assert link.stats.signing_forged == 1 and link.stats.signing_rejected == 1
    assert link.stats.signing_unsigned_rejected == 0
    assert_no_forged_position(link)
    assert link.signing_streams() == 1  # the vehicle's one stream; nothing of the forger's


def test_256_forged_frames_one_per_link_id_before_the_vehicle_speaks(signed_link) -> None:
    link, vehicle, forger = signed_link
    forged = [forger.heartbeat(timestamp=MAX_TIMESTAMP, link_id=i) for i in range(256)]
    send_all(link, forger, forged)
    assert link.stats.received == 0
    for link_id in (0, 1, 255):  # whichever link id the vehicle signs with (ArduPilot: its channel)
        send_all(link, vehicle, [vehicle.heartbeat(link_id=link_id), vehicle.position(GENUINE_LAT_E7)])
    # Heard on every link id (was: none of the 6 genuine frames taken).
    assert link.wait_for("heartbeat", timeout_s=1.0) is not None
    assert genuine_positions(link) == 3 and link.stats.signing_rejected == 256
    assert link.stats.signing_forged == 256
    age_s = link.link_age_s()
    assert age_s is not None and age_s < 1.0


def test_4096_forged_streams_leave_the_stream_table_bounded(signed_link) -> None:
    link, vehicle, forger = signed_link
    send_all(link, vehicle, [vehicle.heartbeat()])
    forged = []
    for component_id in range(16):
        forger.mav.srcComponent = component_id
        forged += [forger.heartbeat(timestamp=MAX_TIMESTAMP - i, link_id=i) for i in range(256)]
    send_all(link, forger, forged)
    assert link.signing_streams() == 1  # only frames that verified make a stream (was 4,096)
    assert link.signing_streams() <= MAX_SIGNING_STREAMS
    assert link.stats.signing_forged == 4096
    send_all(link, vehicle, [vehicle.position(GENUINE_LAT_E7)])
    assert genuine_positions(link) == 1


def test_replayed_genuine_frame_is_still_rejected(signed_link) -> None:
    link, vehicle, _ = signed_link
    heartbeat = vehicle.heartbeat()
    original = vehicle.position(GENUINE_LAT_E7)  # stamped after the heartbeat, as a vehicle sends
    send_all(link, vehicle, [heartbeat, original, original])
    assert genuine_positions(link) == 1 and link.stats.signing_rejected == 1
    assert link.stats.signing_replayed == 1 and link.stats.signing_forged == 0
    # An older stamp than the stream's last, signed with the right key: refused as well.
    send_all(link, vehicle, [vehicle.position(GENUINE_LAT_E7, timestamp=signing_timestamp() - SIGNING_TICKS_PER_S)])
    assert genuine_positions(link) == 1 and link.stats.signing_replayed == 2


def test_genuine_frame_far_in_the_future_never_advances_the_stream(signed_link) -> None:
    # Signed with the right key but stamped 2 min ahead of our clock (beyond MAVLink's 1 min
    # skew): refused and counted, and the vehicle's next frames, stamped now, still go through.
    link, vehicle, _ = signed_link
    send_all(link, vehicle, [vehicle.heartbeat()])
    ahead = signing_timestamp() + 120 * SIGNING_TICKS_PER_S
    send_all(link, vehicle, [vehicle.position(GENUINE_LAT_E7, timestamp=ahead)])
    assert link.stats.signing_future == 1 and genuine_positions(link) == 0
    vehicle.mav.signing.timestamp = signing_timestamp()  # then one tick per frame, as pymavlink signs
    send_all(link, vehicle, [vehicle.position(GENUINE_LAT_E7) for _ in range(5)])
    assert genuine_positions(link) == 5 and link.stats.signing_future == 1


def test_unsigned_frames_are_counted_apart_from_forged_ones(signed_link) -> None:
    link, vehicle, forger = signed_link
    forger.mav.signing.sign_outgoing = False
    send_all(link, forger, [forger.heartbeat() for _ in range(3)])
    forger.mav.signing.sign_outgoing = True
    send_all(link, forger, [forger.heartbeat() for _ in range(2)])
    assert link.stats.signing_unsigned_rejected == 3 and link.stats.signing_forged == 2
    assert link.stats.signing_rejected == 5 and link.stats.received == 0
