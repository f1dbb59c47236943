"""`SignatureVerifier` without sockets: real pymavlink frames, an injected clock (ticks of 10 us).

The order of its checks (signature first), its bounded stream table and the eviction rule that
lets no replay through, and its place inside pymavlink's parser (`install_verifier`).
"""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.signing import (
    SIGNING_SKEW_TICKS,
    SIGNING_TICKS_PER_S,
    SignatureVerdict,
    SignatureVerifier,
    SigningKey,
    install_verifier,
)

KEY = bytes(range(32))
WRONG_KEY = bytes(32)
NOW = 300_000_000_000  # about 2016 in signing ticks; any value works with an injected clock


class Clock:
    def __init__(self, ticks: int = NOW) -> None:
        self.ticks = ticks

    def __call__(self) -> int:
        return self.ticks


def frame(key: bytes, timestamp: int, *, link_id: int = 0, system_id: int = 1, component_id: int = 1) -> bytes:
    """A signed HEARTBEAT as pymavlink builds it, stamped `timestamp`."""
    mav: Any = mavlink2.MAVLink(None, system_id, component_id)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    buf: bytes = mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav)
    return buf


def check(verifier: SignatureVerifier, buf: bytes) -> SignatureVerdict:
    return verifier.check(bytearray(buf), buf[5], buf[6])  # MAVLink 2 header: sysid, compid


def test_forged_frame_changes_nothing_whatever_its_stamp() -> None:
    verifier = SignatureVerifier(SigningKey(KEY), now_ticks=Clock())
    assert check(verifier, frame(KEY, NOW)) is SignatureVerdict.ACCEPTED
    for stamp in (2**48 - 1, NOW + 1, 0):
        assert check(verifier, frame(WRONG_KEY, stamp)) is SignatureVerdict.FORGED
    assert check(verifier, frame(KEY, NOW + 1)) is SignatureVerdict.ACCEPTED  # not "old"
    assert verifier.stream_count == 1 and verifier.newest_accepted_ticks == NOW + 1


def test_a_flipped_bit_anywhere_in_the_signed_part_is_forged() -> None:
    # The hash covers header, payload, CRC, link id and timestamp (the spec's signed part).
    good = frame(KEY, NOW)
    for index in (1, 6, 12, len(good) - 13, len(good) - 8):
        verifier = SignatureVerifier(SigningKey(KEY), now_ticks=Clock())
        bad = bytearray(good)
        bad[index] ^= 0x01
        assert check(verifier, bytes(bad)) is SignatureVerdict.FORGED, index
        assert verifier.stream_count == 0


def test_replays_and_older_stamps_of_a_stream_are_refused() -> None:
    verifier = SignatureVerifier(SigningKey(KEY), now_ticks=Clock())
    first = frame(KEY, NOW)
    assert check(verifier, first) is SignatureVerdict.ACCEPTED
    assert check(verifier, first) is SignatureVerdict.REPLAYED
    assert check(verifier, frame(KEY, NOW - 1)) is SignatureVerdict.REPLAYED
    # The same stamp on another link id is another stream (per (link id, system, component)).
    assert check(verifier, frame(KEY, NOW, link_id=1)) is SignatureVerdict.ACCEPTED


def test_new_stream_older_than_the_skew_and_stamps_beyond_it_are_refused() -> None:
    verifier = SignatureVerifier(SigningKey(KEY), now_ticks=Clock())
    assert check(verifier, frame(KEY, NOW - SIGNING_SKEW_TICKS - 1)) is SignatureVerdict.STALE
    assert check(verifier, frame(KEY, NOW - SIGNING_SKEW_TICKS)) is SignatureVerdict.ACCEPTED
    assert check(verifier, frame(KEY, NOW + SIGNING_SKEW_TICKS + 1, link_id=2)) is SignatureVerdict.FUTURE
    assert check(verifier, frame(KEY, 2**48 - 1)) is SignatureVerdict.FUTURE  # even with the key
    assert check(verifier, frame(KEY, NOW + SIGNING_SKEW_TICKS, link_id=2)) is SignatureVerdict.ACCEPTED
    assert verifier.newest_accepted_ticks == NOW + SIGNING_SKEW_TICKS  # never past the skew


def test_full_table_refuses_a_new_stream_while_every_stream_is_live() -> None:
    clock = Clock()
    verifier = SignatureVerifier(SigningKey(KEY), max_streams=4, now_ticks=clock)
    for link_id in range(4):
        assert check(verifier, frame(KEY, NOW, link_id=link_id)) is SignatureVerdict.ACCEPTED
    clock.ticks += SIGNING_SKEW_TICKS  # exactly the skew later: still live
    assert check(verifier, frame(KEY, clock.ticks, link_id=9)) is SignatureVerdict.STREAMS_FULL
    assert verifier.stream_count == 4 and verifier.evicted == 0
    # The known streams carry on.
    assert check(verifier, frame(KEY, clock.ticks, link_id=0)) is SignatureVerdict.ACCEPTED


def test_eviction_takes_only_a_silent_stream_and_its_replays_stay_refused() -> None:
    clock = Clock()
    verifier = SignatureVerifier(SigningKey(KEY), max_streams=2, now_ticks=clock)
    silent = frame(KEY, NOW, link_id=0)
    assert check(verifier, silent) is SignatureVerdict.ACCEPTED
    clock.ticks += 30 * SIGNING_TICKS_PER_S
    assert check(verifier, frame(KEY, clock.ticks, link_id=1)) is SignatureVerdict.ACCEPTED
    clock.ticks += 31 * SIGNING_TICKS_PER_S  # link id 0 silent for 61 s, link id 1 for 31 s
    assert check(verifier, frame(KEY, clock.ticks, link_id=2)) is SignatureVerdict.ACCEPTED
    assert verifier.evicted == 1 and verifier.stream_count == 2
    # The evicted stream's frames come back as a new stream older than the skew: refused.
    assert check(verifier, silent) is SignatureVerdict.STALE
    # ... even when the wall clock is stepped back afterwards (the reference never goes back).
    clock.ticks = NOW
    assert check(verifier, silent) is SignatureVerdict.STALE
    assert check(verifier, frame(KEY, NOW + 1, link_id=0)) is SignatureVerdict.STALE


def test_4096_forged_streams_add_no_entry() -> None:
    verifier = SignatureVerifier(SigningKey(KEY), now_ticks=Clock())
    for component_id in range(16):
        for link_id in range(256):
            buf = frame(WRONG_KEY, NOW, link_id=link_id, component_id=component_id)
            assert check(verifier, buf) is SignatureVerdict.FORGED
    assert verifier.stream_count == 0 and verifier.evicted == 0


def test_installed_verifier_decides_inside_pymavlinks_parser() -> None:
    clock = Clock()
    receiver: Any = mavlink2.MAVLink(None)
    receiver.robust_parsing = True
    receiver.signing.secret_key = KEY
    receiver.signing.allow_unsigned_callback = lambda *_: False
    verdicts: list[SignatureVerdict] = []
    install_verifier(receiver, SignatureVerifier(SigningKey(KEY), now_ticks=clock), on_verdict=verdicts.append)
    got = [receiver.parse_buffer(buf)[0].get_type() for buf in (frame(WRONG_KEY, 2**48 - 1), frame(KEY, NOW))]
    assert got == ["BAD_DATA", "HEARTBEAT"]
    assert verdicts == [SignatureVerdict.FORGED, SignatureVerdict.ACCEPTED]
    assert receiver.signing.stream_timestamps == {}  # pymavlink's own table is never used


def test_install_refuses_a_parser_without_check_signature() -> None:
    with pytest.raises(TypeError, match="check_signature"):
        install_verifier(object(), SignatureVerifier(SigningKey(KEY)))
