"""Garbage on the wire: random bytes and damaged MAVLink frames over real UDP.

Real frames are built with pymavlink and damaged the ways a radio or an attacker damages them:
a flipped CRC byte, a wrong length field (longer or shorter), a truncated frame, a bad start
byte (magic), a flipped payload or header byte, two frames glued with damage between them, or
plain random bytes. Each damaged datagram is sent at the bridge's `VehicleLink` socket and at
the simulator's, and is followed by a valid datagram. Neither may crash; every damaged
datagram must be counted; and the valid frame right after it must arrive intact (the bridge
parses one datagram at a time, so a damaged length cannot swallow the next datagram).
"""

from __future__ import annotations

import socket
import time
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.link import VehicleLink
from sitl.geodesy import GeodeticPoint
from sitl.manifest import manifest_for_count
from sitl.simulator import SimulatorHandle

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
FUZZ = settings(
    deadline=None, max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
#: Bytes of a MAVLink 2 header holding the message id: a flip there can name an unknown message,
#: which pymavlink returns as UNKNOWN before checking the CRC (the bridge counts it as bad data,
#: the simulator ignores it as an unknown type); the other damages are CRC or framing errors.
MSGID_BYTES = (7, 8, 9)


def sample_frames(system_id: int) -> list[bytes]:
    """Real MAVLink 2 frames of several types and lengths from `system_id`."""
    mav = mavlink2.MAVLink(None, system_id, 1)
    msgs = [
        mav.heartbeat_encode(2, 12, 1, 0, 3),
        mav.global_position_int_encode(1000, 473977420, 85455940, 488000, 10000, 1, 2, 3, 4),
        mav.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0),
        mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDC7, 0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0),
        mav.statustext_encode(6, b"hello fuzz"),
        mav.ping_encode(123, 7, 0, 0),
    ]
    frames = []
    for msg in msgs:
        frames.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return frames


@st.composite
def damaged_datagram(draw: st.DrawFn, *, system_id: int) -> tuple[str, bytes]:
    frame = draw(st.sampled_from(sample_frames(system_id)))
    kind = draw(
        st.sampled_from(["crc", "length_longer", "length_shorter", "truncated", "magic", "flip", "glued", "random"])
    )
    buf = bytearray(frame)
    if kind == "crc":
        k = len(buf) - draw(st.integers(1, 2))
        buf[k] ^= draw(st.integers(1, 255))
    elif kind == "length_longer":
        buf[1] = min(255, buf[1] + draw(st.integers(1, 200)))
    elif kind == "length_shorter":
        buf[1] = max(0, buf[1] - draw(st.integers(1, max(1, buf[1]))))
    elif kind == "truncated":
        buf = buf[: draw(st.integers(1, len(buf) - 1))]
    elif kind == "magic":
        buf[0] = draw(st.integers(0, 255).filter(lambda b: b not in (0xFD, 0xFE)))
    elif kind == "flip":
        k = draw(st.integers(1, len(buf) - 1).filter(lambda i: i not in MSGID_BYTES))
        buf[k] ^= draw(st.integers(1, 255))
    elif kind == "glued":
        # A truncated frame with a whole one after it, in one datagram: the whole one may be
        # taken or lost, but the damage must be counted.
        buf = buf[: draw(st.integers(3, len(buf) - 1))] + bytearray(draw(st.sampled_from(sample_frames(system_id))))
    else:
        buf = bytearray(draw(st.binary(min_size=1, max_size=300)))
    return kind, bytes(buf)


# --- the bridge's socket ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def bridge_link():
    from bridge.apps.netports import free_udp_port_block

    port = free_udp_port_block(1)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=1).open()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    yield link, sender, port
    sender.close()
    link.close()


def wait(predicate, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


def bad_count(link: VehicleLink) -> int:
    return link.stats.bad_data + link.stats.foreign_system


def home_frame(seq: int) -> bytes:
    """A valid HOME_POSITION (a type no damaged frame carries), its latitude tagged with `seq`."""
    mav = mavlink2.MAVLink(None, 1, 1)
    mav.seq = seq % 256
    return mav.home_position_encode(473977420 + seq, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0).pack(mav)


@FUZZ
@given(case=damaged_datagram(system_id=1))
def test_bridge_counts_damage_and_takes_the_next_datagram(bridge_link, case: tuple[str, bytes]) -> None:
    link, sender, port = bridge_link
    kind, damaged = case
    n_home = link.stats.received_by_type["HOME_POSITION"]
    datagrams = link.stats.datagrams_in
    bad = bad_count(link)
    sender.sendto(damaged, ("127.0.0.1", port))
    assert wait(lambda: link.stats.datagrams_in == datagrams + 1), "damaged datagram not read"
    sender.sendto(home_frame(n_home + 1), ("127.0.0.1", port))
    # The valid datagram after the damage arrives whole, exactly once, with its own content.
    assert wait(lambda: link.stats.received_by_type["HOME_POSITION"] == n_home + 1), kind
    assert link.latest("home").value.lat_deg == pytest.approx((473977420 + n_home + 1) * 1e-7)
    assert link.reading()
    if kind != "random":  # random bytes may happen to hold nothing countable (or a valid frame)
        assert bad_count(link) > bad, (kind, damaged.hex())


def test_bridge_survives_a_burst_of_random_datagrams_and_flies_on(bridge_link) -> None:
    import random

    link, sender, port = bridge_link
    rng = random.Random(6)
    bad = link.stats.bad_data
    datagrams = link.stats.datagrams_in
    frames = sample_frames(1)
    for _ in range(500):
        if rng.random() < 0.5:
            sender.sendto(rng.randbytes(rng.randint(1, 400)), ("127.0.0.1", port))
        else:
            f = bytearray(rng.choice(frames))
            f[rng.randrange(len(f))] ^= rng.randint(1, 255)
            sender.sendto(bytes(f[: rng.randint(1, len(f))]), ("127.0.0.1", port))
        time.sleep(0.0005)  # paced so the socket buffer never overflows: every datagram is read
    assert wait(lambda: link.stats.datagrams_in >= datagrams + 500)
    n_good = link.stats.received_by_type["GLOBAL_POSITION_INT"]
    sender.sendto(frames[1], ("127.0.0.1", port))
    assert wait(lambda: link.stats.received_by_type["GLOBAL_POSITION_INT"] > n_good)
    assert link.stats.bad_data - bad > 300 and link.reading()


# --- the simulator's socket ------------------------------------------------------------------
@pytest.fixture(scope="module")
def simulator():
    from bridge.apps.netports import free_udp_port_block

    port = free_udp_port_block(1)
    m = replace(manifest_for_count(1, HOME, base_port=port), gcs_port=None)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", port))  # where the vehicle sends
    client.settimeout(0.02)
    with SimulatorHandle(m) as sim:
        yield sim, client
    client.close()


def ping_answered(sim: SimulatorHandle, client: socket.socket, seq: int, *, timeout_s: float = 2.0) -> bool:
    """Send a PING (a request) and wait for the vehicle's PING answer with the same seq."""
    mav = mavlink2.MAVLink(None, 255, 190)
    client.sendto(mav.ping_encode(seq, seq % 2**32, 0, 0).pack(mav), ("127.0.0.1", sim.bound_port(1)))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            data = client.recv(65535)
        except (socket.timeout, BlockingIOError):
            continue
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "PING" and msg.seq == seq and msg.target_system == 255:
                return True
        parser = mavlink2.MAVLink(None)  # datagrams carry whole frames
        parser.robust_parsing = True
    return False


@FUZZ
@given(case=damaged_datagram(system_id=255), seq=st.integers(1, 2**32 - 1))
def test_simulator_counts_damage_and_answers_the_next_request(simulator, case: tuple[str, bytes], seq: int) -> None:
    sim, client = simulator
    kind, damaged = case
    counters = sim.link(1).counters
    bad = counters.bad_messages_in
    datagrams = counters.datagrams_in
    client.sendto(damaged, ("127.0.0.1", sim.bound_port(1)))
    assert wait(lambda: counters.datagrams_in == datagrams + 1)
    assert ping_answered(sim, client, seq), kind
    if kind not in ("random", "glued"):
        assert counters.bad_messages_in > bad, (kind, damaged.hex())
    assert sim.truth(1).time_s > 0 and not sim.truth(1).armed  # still running, nothing obeyed


def test_simulator_survives_a_burst_of_random_datagrams(simulator) -> None:
    import random

    sim, client = simulator
    rng = random.Random(5)
    bad = sim.link(1).counters.bad_messages_in
    datagrams = sim.link(1).counters.datagrams_in
    for _ in range(500):
        client.sendto(rng.randbytes(rng.randint(1, 400)), ("127.0.0.1", sim.bound_port(1)))
        time.sleep(0.0005)
    assert wait(lambda: sim.link(1).counters.datagrams_in >= datagrams + 500)
    assert ping_answered(sim, client, 77)
    assert sim.link(1).counters.bad_messages_in - bad > 300
    assert not sim.truth(1).armed
