"""MAVLink 2 inbound signature checks in the firmware's order: the MAVLink C library's.

ArduPilot (and PX4 where it signs) check signatures with the C library's
`mavlink_signature_check` (`mavlink_helpers.h`, generated from the mavlink generator's C
templates; read in github.com/mavlink/c_library_v2, mavlink_helpers.h at commit 2a9c240e).
For a signed frame, in this order:

1. The signature: SHA-256 over the key, the header (10 bytes), the payload, the CRC (2) and the
   signature block's link id (1) and timestamp (6); its first 6 bytes must equal the frame's
   last 6. A mismatch is MAVLINK_SIGNING_STATUS_BAD_SIGNATURE, and nothing else is touched:
   no stream entry, no timestamp.
2. The stream (link id, system id, component id) is looked up in the signing streams table.
   A new stream is refused as TOO_MANY_STREAMS when the table already holds
   MAVLINK_MAX_SIGNING_STREAMS (16, `mavlink_types.h`) streams (entries are never dropped), then
   as OLD_TIMESTAMP when `timestamp + 6000*1000 < signing->timestamp` (more than one minute,
   in 10 us units, behind the link's timestamp); otherwise it is added.
   A known stream is refused as REPLAY unless its timestamp is strictly newer than the
   stream's last one.
3. Only then is the stream's timestamp stored, and the link's timestamp (`signing->timestamp`,
   the same field that stamps outgoing frames) raised to the frame's if that is newer.

pymavlink 2.4.50's `MAVLink.check_signature` stores the stream's timestamp before it compares
the signature, so one forged frame stamped 2^48-1 makes every later genuine frame of its stream
"old" and every forged stream adds an entry for good; the firmware does neither, and the
simulator follows the firmware ("firmware wins"). ArduPilot keeps one table for all its
channels (`GCS_MAVLINK::signing_streams`, libraries/GCS_MAVLink/GCS_Signing.cpp at commit
006b9728); a simulated vehicle has one link, so here it is one table per vehicle link.

Pure: no sockets and no pymavlink; `sitl.link` installs `FirmwareSignatureCheck.check` in place
of pymavlink's on the parsers it creates.
"""

from __future__ import annotations

import hashlib
import hmac
from enum import Enum
from typing import Protocol

#: MAVLINK_MAX_SIGNING_STREAMS of the C library (`mavlink_types.h`).
MAX_SIGNING_STREAMS = 16
#: A new stream may be this far behind the link's timestamp (10 us units: one minute).
NEW_STREAM_MAX_AGE_TICKS = 6000 * 1000
#: A MAVLink 2 signature block: link id (1 byte), timestamp (6, little-endian), signature (6).
SIGNATURE_BLOCK_BYTES = 13
SIGNATURE_BYTES = 6
#: The MAVLink 2 header ahead of the payload (bytes).
HEADER_BYTES = 10
#: The CRC between the payload and the signature block (bytes).
CRC_BYTES = 2

#: A signing stream: (link id, system id, component id).
StreamKey = tuple[int, int, int]


class SigningStatus(Enum):
    """What the check made of one signed frame (the C library's MAVLINK_SIGNING_STATUS_*)."""

    OK = "ok"
    BAD_SIGNATURE = "bad_signature"
    """The signature does not verify with the link's key: forged (or another key)."""
    REPLAY = "replay"
    """A known stream whose timestamp is not newer than its last one."""
    TOO_MANY_STREAMS = "too_many_streams"
    """A new stream while the table holds MAX_SIGNING_STREAMS streams."""
    OLD_TIMESTAMP = "old_timestamp"
    """A new stream stamped more than a minute behind the link's timestamp."""


class LinkTimestamp(Protocol):
    """Where the link's signing timestamp lives (C's `signing->timestamp`): the encoder's
    signing state, so that what the vehicle sends is stamped at least as new as what it took."""

    timestamp: int


class FirmwareSignatureCheck:
    """`mavlink_signature_check` of the MAVLink C library, for one vehicle link.

    `link` holds the link's timestamp (read for the new-stream age rule, raised by every frame
    taken); the table of streams is this object's and only ever grows, to MAX_SIGNING_STREAMS.
    """

    def __init__(self, secret_key: bytes, *, link: LinkTimestamp, max_streams: int = MAX_SIGNING_STREAMS) -> None:
        if len(secret_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(secret_key)}")
        if max_streams < 1:
            raise ValueError(f"max_streams must be at least 1, got {max_streams}")
        self._secret_key = bytes(secret_key)
        self._link = link
        self.max_streams = max_streams
        self._streams: dict[StreamKey, int] = {}

    @property
    def stream_count(self) -> int:
        """How many (link id, system, component) streams the table holds."""
        return len(self._streams)

    def last_timestamp(self, stream: StreamKey) -> int | None:
        """The last timestamp taken on `stream`, or None for a stream not in the table."""
        return self._streams.get(stream)

    def check(self, frame: bytes | bytearray, src_system: int, src_component: int) -> SigningStatus:
        """Judge one signed MAVLink 2 `frame` (the whole frame, its signature block last)."""
        if len(frame) < HEADER_BYTES + CRC_BYTES + SIGNATURE_BLOCK_BYTES:
            return SigningStatus.BAD_SIGNATURE
        # The frame up to its signature is exactly what the C library hashes after the key:
        # header, payload (msg->len bytes), CRC, link id and timestamp.
        expected = hashlib.sha256(self._secret_key + bytes(frame[:-SIGNATURE_BYTES])).digest()[:SIGNATURE_BYTES]
        if not hmac.compare_digest(expected, bytes(frame[-SIGNATURE_BYTES:])):
            return SigningStatus.BAD_SIGNATURE
        link_id = frame[-SIGNATURE_BLOCK_BYTES]
        timestamp = int.from_bytes(frame[-SIGNATURE_BLOCK_BYTES + 1 : -SIGNATURE_BYTES], "little")
        stream = (link_id, src_system, src_component)
        last = self._streams.get(stream)
        if last is None:
            if len(self._streams) >= self.max_streams:
                return SigningStatus.TOO_MANY_STREAMS
            if timestamp + NEW_STREAM_MAX_AGE_TICKS < self._link.timestamp:
                return SigningStatus.OLD_TIMESTAMP
        elif timestamp <= last:
            return SigningStatus.REPLAY
        self._streams[stream] = timestamp
        if timestamp > self._link.timestamp:
            self._link.timestamp = timestamp
        return SigningStatus.OK
