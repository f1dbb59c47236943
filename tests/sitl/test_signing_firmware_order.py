"""The simulated vehicle checks MAVLink 2 signatures as the firmware does (the C library's order).

Over real UDP on 127.0.0.1 to a signed simulator vehicle, from a plain pymavlink codec on the
planner's side: a forged frame stamped 2^48-1 does not deafen the vehicle to the genuine frames
after it on the same stream, forged frames make no stream entries, the stream table holds at
most 16 streams (the 17th new one is refused, the known ones still heard), a replayed frame and
a new stream stamped more than a minute behind the vehicle's clock are refused; each refusal is
counted under its reason in the link's counters.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.link import signing_timestamp_now
from sitl.manifest import manifest_for_count
from sitl.simulator import SimulatorHandle
from tests.sitl.conftest import FAST_PARAMS, HOME, Client, wait_until

KEY = bytes.fromhex("3e" * 16 + "c1" * 16)
WRONG_KEY = bytes(32)
MAX_TIMESTAMP = 2**48 - 1
#: One minute of signing time (10 us units): the C library's limit on a new stream's age.
ONE_MINUTE_TICKS = 60 * 100_000
PLANNER_SYSTEM, PLANNER_COMPONENT = 255, 190
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
#: Long enough for a command's ACK over loopback (the simulator answers within a physics tick).
ACK_TIMEOUT_S = 1.5
#: How long a refused frame is given to (wrongly) produce an ACK.
NO_ACK_TIMEOUT_S = 0.6


@pytest.fixture
def signed(free_udp_base_port) -> Iterator[tuple[SimulatorHandle, Client]]:
    port = free_udp_base_port(1)
    m = manifest_for_count(1, HOME, base_port=port, params=FAST_PARAMS)
    m = replace(m, gcs_port=None, vehicles=(replace(m.vehicles[0], signing_key_hex=KEY.hex()),))
    client = Client(port, system_id=PLANNER_SYSTEM, component_id=PLANNER_COMPONENT)
    try:
        with SimulatorHandle(m) as sim:
            client.vehicle_addr = ("127.0.0.1", sim.bound_port(1))
            client.pump(0.2)
            yield sim, client
    finally:
        client.close()


class Signer:
    """Frames of one signing stream (link id, system, component), signed with `key`."""

    def __init__(
        self, key: bytes, *, link_id: int = 0, timestamp: int | None = None, component_id: int = PLANNER_COMPONENT
    ) -> None:
        self.mav = mavlink2.MAVLink(None, PLANNER_SYSTEM, component_id)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = signing_timestamp_now() if timestamp is None else timestamp

    def command(self, command: int, *params: float) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        frame = mavlink2.MAVLink_command_long_message(1, 1, command, 0, *p).pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(frame)


def send(client: Client, frame: bytes) -> None:
    assert client.vehicle_addr is not None
    client.sock.sendto(frame, client.vehicle_addr)


def ack_of(client: Client, frame: bytes, *, command: int = ARM, timeout_s: float = ACK_TIMEOUT_S):
    """Send `frame` (a COMMAND_LONG of `command`) and return its COMMAND_ACK, or None."""
    client.pump(0.0)  # forget what came before: only an answer to this frame counts
    send(client, frame)
    return client.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)


def test_a_forged_frame_stamped_2_48_does_not_deafen_the_vehicle_to_genuine_frames(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    # The forger knows the planner's stream (link id 0, 255/190) and stamps it as far ahead as
    # the 6 bytes go; under pymavlink's order the vehicle would store that stamp first.
    forged = Signer(WRONG_KEY, timestamp=MAX_TIMESTAMP).command(ARM, 1.0)
    assert ack_of(client, forged, timeout_s=NO_ACK_TIMEOUT_S) is None
    assert not sim.truth(1).armed
    # Genuine frames on that same stream, stamped now: every one acted on.
    planner = Signer(KEY)
    for i in range(6):
        arm = i % 2 == 0
        ack = ack_of(client, planner.command(ARM, 1.0 if arm else 0.0))
        assert ack is not None, f"genuine frame {i} after the forgery was not answered"
        assert ack.result == ACCEPTED
        assert wait_until(lambda arm=arm: sim.truth(1).armed == arm, 1.0), f"genuine frame {i} not acted on"
    assert counters.signing_forged_in == 1
    assert counters.signing_replayed_in == 0
    assert counters.unsigned_rejected_in == 1  # the total of every signing refusal


def test_forged_frames_make_no_stream_entries(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    # Forged frames stamped 2^48-1 on 40 link ids: none of them takes a place in the table...
    for link_id in range(40):
        send(client, Signer(WRONG_KEY, link_id=link_id, timestamp=MAX_TIMESTAMP).command(ARM, 0.0))
    assert wait_until(lambda: counters.signing_forged_in == 40, 2.0), counters
    # ...so 16 genuine new streams on the same link ids all fit, and each is answered.
    for link_id in range(16):
        ack = ack_of(client, Signer(KEY, link_id=link_id).command(ARM, 0.0))
        assert ack is not None, f"genuine stream on link id {link_id} refused after forgeries"
    assert counters.signing_too_many_streams_in == 0


def test_the_seventeenth_new_stream_is_refused_as_too_many(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    streams = [Signer(KEY, link_id=link_id) for link_id in range(17)]
    for link_id, stream in enumerate(streams[:16]):
        ack = ack_of(client, stream.command(ARM, 0.0))
        assert ack is not None, f"new stream {link_id + 1} of 16 refused"
    assert ack_of(client, streams[16].command(ARM, 0.0), timeout_s=NO_ACK_TIMEOUT_S) is None
    assert counters.signing_too_many_streams_in == 1
    # A stream from another component is a new stream too, and refused the same way.
    other = Signer(KEY, component_id=191)
    assert ack_of(client, other.command(ARM, 0.0), timeout_s=NO_ACK_TIMEOUT_S) is None
    assert counters.signing_too_many_streams_in == 2
    # The known streams are still heard (no eviction, no harm to them).
    for link_id in (0, 15):
        ack = ack_of(client, streams[link_id].command(ARM, 0.0))
        assert ack is not None, f"known stream on link id {link_id} refused once the table was full"
    assert counters.signing_forged_in == counters.signing_replayed_in == 0


def test_a_replayed_genuine_frame_is_refused(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    planner = Signer(KEY)
    arm = planner.command(ARM, 1.0)
    ack = ack_of(client, arm)
    assert ack is not None and ack.result == ACCEPTED
    assert wait_until(lambda: sim.truth(1).armed, 1.0)
    ack = ack_of(client, planner.command(ARM, 0.0))
    assert ack is not None and ack.result == ACCEPTED
    assert wait_until(lambda: not sim.truth(1).armed, 1.0)
    # The very same signed bytes of the arm command again: refused, the vehicle stays disarmed.
    assert ack_of(client, arm, timeout_s=NO_ACK_TIMEOUT_S) is None
    assert not sim.truth(1).armed
    assert counters.signing_replayed_in == 1
    assert counters.signing_forged_in == 0


def test_a_new_stream_older_than_a_minute_is_refused_and_makes_no_entry(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    stale = Signer(KEY, link_id=5, timestamp=signing_timestamp_now() - 2 * ONE_MINUTE_TICKS)
    assert ack_of(client, stale.command(ARM, 0.0), timeout_s=NO_ACK_TIMEOUT_S) is None
    assert counters.signing_old_timestamp_in == 1
    # Within the minute is fine, and the refused frame left no entry behind to replay against.
    recent = Signer(KEY, link_id=5, timestamp=signing_timestamp_now() - ONE_MINUTE_TICKS // 2)
    assert ack_of(client, recent.command(ARM, 0.0)) is not None
    assert counters.signing_replayed_in == 0


def test_unsigned_frames_are_counted_as_unsigned(signed) -> None:
    sim, client = signed
    counters = sim.link(1).counters
    unsigned = mavlink2.MAVLink(None, PLANNER_SYSTEM, PLANNER_COMPONENT)
    frame = bytes(mavlink2.MAVLink_command_long_message(1, 1, ARM, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(unsigned))
    assert ack_of(client, frame, timeout_s=NO_ACK_TIMEOUT_S) is None
    assert counters.signing_unsigned_in == 1
    assert counters.unsigned_rejected_in == 1
    assert counters.signing_forged_in == 0


class _LinkClock:
    def __init__(self, timestamp: int) -> None:
        self.timestamp = timestamp


def test_the_check_leaves_no_trace_of_a_forged_frame_and_raises_the_link_clock_on_a_genuine_one() -> None:
    """The pure check, no sockets: the C library's order and its effect on the link's timestamp."""
    # Imported here so that the UDP tests above run (and fail) on a simulator without the module.
    from sitl.signing import FirmwareSignatureCheck, SigningStatus

    now = signing_timestamp_now()
    clock = _LinkClock(now)
    check = FirmwareSignatureCheck(KEY, link=clock)
    forged = Signer(WRONG_KEY, timestamp=MAX_TIMESTAMP).command(ARM, 1.0)
    assert check.check(forged, PLANNER_SYSTEM, PLANNER_COMPONENT) is SigningStatus.BAD_SIGNATURE
    assert check.stream_count == 0 and clock.timestamp == now
    genuine = Signer(KEY, timestamp=now + 500).command(ARM, 1.0)
    assert check.check(genuine, PLANNER_SYSTEM, PLANNER_COMPONENT) is SigningStatus.OK
    assert check.last_timestamp((0, PLANNER_SYSTEM, PLANNER_COMPONENT)) == now + 500
    assert clock.timestamp == now + 500  # what the vehicle sends next is stamped at least this
    assert check.check(genuine, PLANNER_SYSTEM, PLANNER_COMPONENT) is SigningStatus.REPLAY
    # A frame whose bytes were changed after signing is forged, even with a valid-looking block.
    tampered = bytearray(Signer(KEY, timestamp=now + 600).command(ARM, 1.0))
    tampered[12] ^= 0x01
    assert check.check(tampered, PLANNER_SYSTEM, PLANNER_COMPONENT) is SigningStatus.BAD_SIGNATURE
    assert check.last_timestamp((0, PLANNER_SYSTEM, PLANNER_COMPONENT)) == now + 500
