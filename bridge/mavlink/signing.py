"""MAVLink 2 message signing: the mission's key file, and signing on a pymavlink connection.

The key file holds the 32-byte secret either as 64 hexadecimal digits (whitespace ignored) or
as the base64 form Mission Planner shows and exports (44 characters with padding). A key file
that its group or other users may read or write is refused, as ssh refuses a private key: a
shared secret that anyone on the machine can read signs nothing worth trusting.

The key never reaches a log, a message or a `repr`: errors name the file and the reason only,
and `SigningKey` prints as redacted. `SigningKey.fingerprint` (the first 4 bytes of the key's
SHA-256) is safe to log and lets an operator see that two processes hold the same key.

`configure_connection` sets up pymavlink's signing on one connection: every outbound message
is signed; inbound messages that are unsigned or fail the signature check (wrong key, or an
old timestamp: replay protection per (link id, system, component) stream) are rejected when
signing is required, accepted when it is not. Timestamps count 10 us units since 2015-01-01
00:00:00 UTC, from the wall clock, as the MAVLink signing spec asks; pymavlink advances ours by
one per message sent.

Inbound signatures are checked by our `SignatureVerifier`, not by pymavlink's
`MAVLink.check_signature`: pymavlink (2.4.50) writes a frame's timestamp into its stream table
*before* it compares the signature, so one forged frame stamped 2^48-1 made every later genuine
frame of that stream "old", one per link id (256 frames) deafened a link to a vehicle before it
spoke, and every forged (link id, system, component) added an entry for good. The verifier
checks the signature first and changes no state for a frame that fails it; see its docstring
for the order of the checks and the bound on its table.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bridge.errors import ConfigError
from bridge.mission.safe_io import MAX_KEY_FILE_BYTES, read_bounded

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

#: A MAVLink 2 signing secret is 32 bytes.
SIGNING_KEY_BYTES = 32
SIGNING_KEY_HEX_DIGITS = 2 * SIGNING_KEY_BYTES
#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_TICKS_PER_S = 100_000
#: MAVLink's clock skew: a new stream may start this far behind our clock (the spec's one
#: minute), and no frame stamped further ahead of it is taken (ticks of 10 us).
SIGNING_SKEW_TICKS = 60 * SIGNING_TICKS_PER_S
#: How many (link id, system, component) streams a vehicle link remembers: a vehicle has a few
#: (one per component and signing link id); an observe feed hears a whole fleet.
MAX_SIGNING_STREAMS = 64
MAX_SIGNING_STREAMS_OBSERVE = 1024
#: A MAVLink 2 signature block: link id (1 byte), timestamp (6, little-endian), signature (6).
SIGNATURE_BLOCK_BYTES = 13
SIGNATURE_BYTES = 6
#: Permission bits that let someone other than the owner read or change the key file.
_SHARED_MODE_BITS = stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH
#: The field a mission's key file errors are reported under.
KEY_FILE_FIELD = "signing.key_file"


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte MAVLink 2 signing secret that never prints itself."""

    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if len(self.secret) != SIGNING_KEY_BYTES:
            raise ValueError(f"a signing key is {SIGNING_KEY_BYTES} bytes, got {len(self.secret)}")

    def __repr__(self) -> str:
        return f"SigningKey(<redacted>, fingerprint={self.fingerprint})"

    __str__ = __repr__

    @property
    def fingerprint(self) -> str:
        """First 4 bytes of the key's SHA-256, in hex: safe to log, says which key is in use."""
        return hashlib.sha256(self.secret).hexdigest()[:8]

    def hex(self) -> str:
        """The secret as 64 lowercase hex digits (for the simulator's manifest only)."""
        return self.secret.hex()


@dataclass(frozen=True)
class LinkSigning:
    """How one link signs: the key, whether unsigned traffic is refused, and its link id."""

    key: SigningKey
    require: bool = True
    """Refuse unsigned or wrongly signed inbound messages (else accept them, still signing ours)."""
    link_id: int = 0
    """MAVLink 2 signing link id (0-255); replay protection is per (link id, system, component)."""


def parse_key_text(text: str) -> SigningKey:
    """A key from a key file's text: 64 hex digits, or base64 of 32 bytes.

    Raises ValueError with a reason that never quotes the text (it is a secret).
    """
    compact = "".join(text.split())
    if len(compact) == SIGNING_KEY_HEX_DIGITS and all(c in "0123456789abcdefABCDEF" for c in compact):
        return SigningKey(bytes.fromhex(compact))
    try:
        raw = base64.b64decode(compact, validate=True)
    except (binascii.Error, ValueError):
        raw = b""
    if len(raw) == SIGNING_KEY_BYTES:
        return SigningKey(raw)
    raise ValueError(
        f"must hold a {SIGNING_KEY_BYTES}-byte key as {SIGNING_KEY_HEX_DIGITS} hex digits "
        f"(or Mission Planner's base64 form)"
    )


def check_key_file_mode(path: Path) -> None:
    """Refuse a key file that its group or other users can read or write (ConfigError)."""
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & _SHARED_MODE_BITS:
        raise ConfigError(
            KEY_FILE_FIELD,
            f"key file {path} is readable or writable by other users (mode {mode:04o}); restrict it: chmod 600 {path}",
        )


def read_key_file(path: Path) -> SigningKey:
    """Read and check a mission's key file; raises ConfigError naming `signing.key_file`.

    The file goes through `safe_io.read_bounded`: a regular file (no device or FIFO, also
    behind a symlink) of at most `MAX_KEY_FILE_BYTES`. The content is checked before the
    permissions so that a malformed file says so first; in neither case is any of it echoed.
    """
    data = read_bounded(path, field=KEY_FILE_FIELD, max_bytes=MAX_KEY_FILE_BYTES)
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        # The decode error's message quotes a byte of the file: say only what kind it is.
        raise ConfigError(KEY_FILE_FIELD, f"cannot read {path}: not ASCII text") from None
    try:
        key = parse_key_text(text)
    except ValueError as exc:
        raise ConfigError(KEY_FILE_FIELD, str(exc)) from None
    check_key_file_mode(path)
    return key


def signing_timestamp(wall_s: float | None = None) -> int:
    """The MAVLink 2 signing timestamp at wall-clock time `wall_s` (default: now)."""
    now_s = time.time() if wall_s is None else wall_s
    return max(0, int((now_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S))


class SignatureVerdict(Enum):
    """What `SignatureVerifier.check` made of one signed frame."""

    ACCEPTED = "accepted"
    FORGED = "forged"
    """The signature does not verify with our key: anyone may have sent it."""
    REPLAYED = "replayed"
    """Verified, but not newer than its stream's last frame: a replay (or a reordered frame)."""
    STALE = "stale"
    """Verified, a new stream whose timestamp is more than the skew behind our clock."""
    FUTURE = "future"
    """Verified, but stamped more than the skew ahead of our clock."""
    STREAMS_FULL = "streams_full"
    """Verified, a new stream while the table is full of streams heard within the skew."""


class SignatureVerifier:
    """MAVLink 2 inbound signature checks in the order that a forger cannot use against us.

    For each signed frame, in this order:

    1. The signature: the first 6 bytes of SHA-256(key + the frame up to its signature, i.e.
       header, payload, CRC, link id and timestamp), as the MAVLink 2 signing spec defines it,
       compared in constant time. A frame that fails is FORGED and changes nothing: only the
       key's holders can move the table, so a forger can neither stamp a stream 2^48-1 (which
       would make every genuine frame after it "old") nor add entries.
    2. Our clock's reference, `now`: the largest wall-clock timestamp seen so far (it never
       goes back, so a clock stepped back cannot reopen what an eviction closed, see below).
    3. A timestamp more than `skew_ticks` (one minute, the spec's allowance) ahead of `now`
       is FUTURE and refused: even a key holder (or a vehicle with a wrong clock) cannot push a
       stream so far ahead that its own later frames, or anyone's, are refused for long.
    4. A known stream takes only a newer timestamp (else REPLAYED: replay protection); a new
       stream only one no more than the skew behind `now` (else STALE, as pymavlink does).
    5. Only then is the stream's timestamp stored.

    The table is bounded by `max_streams`. A new stream that finds it full evicts the stream
    with the oldest timestamp, and only if that timestamp is more than the skew behind `now`;
    otherwise the new stream is refused (STREAMS_FULL) and nothing is evicted. Why an eviction
    lets no replay through: a frame of an evicted stream with a timestamp t no newer than its
    last one L (every frame it ever had taken) meets the new-stream rule, and t + skew <= L +
    skew < now, with `now` never going back: it is refused as STALE, exactly as the entry
    would have refused it as REPLAYED. A live stream (heard within the skew) is never evicted,
    and since only verified frames make entries, only key holders can fill the table at all.
    """

    def __init__(
        self,
        key: SigningKey,
        *,
        max_streams: int = MAX_SIGNING_STREAMS,
        skew_ticks: int = SIGNING_SKEW_TICKS,
        now_ticks: Callable[[], int] = signing_timestamp,
    ) -> None:
        if max_streams < 1:
            raise ValueError(f"max_streams must be at least 1, got {max_streams}")
        self._secret = key.secret
        self.max_streams = max_streams
        self.skew_ticks = skew_ticks
        self._now_ticks = now_ticks
        self._reference_ticks = 0
        self._streams: dict[tuple[int, int, int], int] = {}
        self.newest_accepted_ticks = 0
        """The newest timestamp taken (at most the skew ahead of our clock): ours follow it."""
        self.evicted = 0
        """Streams dropped from the full table (each one silent for longer than the skew)."""

    @property
    def stream_count(self) -> int:
        """How many (link id, system, component) streams the table holds."""
        return len(self._streams)

    def check(self, frame: bytes | bytearray, src_system: int, src_component: int) -> SignatureVerdict:
        """Judge one signed MAVLink 2 `frame` (the whole frame, its signature block last)."""
        if len(frame) < SIGNATURE_BLOCK_BYTES:
            return SignatureVerdict.FORGED
        expected = hashlib.sha256(self._secret + bytes(frame[:-SIGNATURE_BYTES])).digest()[:SIGNATURE_BYTES]
        if not hmac.compare_digest(expected, bytes(frame[-SIGNATURE_BYTES:])):
            return SignatureVerdict.FORGED
        link_id = frame[-SIGNATURE_BLOCK_BYTES]
        timestamp = int.from_bytes(frame[-SIGNATURE_BLOCK_BYTES + 1 : -SIGNATURE_BYTES], "little")
        self._reference_ticks = max(self._reference_ticks, self._now_ticks())
        now = self._reference_ticks
        if timestamp > now + self.skew_ticks:
            return SignatureVerdict.FUTURE
        stream = (link_id, src_system, src_component)
        last = self._streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return SignatureVerdict.REPLAYED
        elif timestamp + self.skew_ticks < now:
            return SignatureVerdict.STALE
        elif len(self._streams) >= self.max_streams and not self._evict_silent(now):
            return SignatureVerdict.STREAMS_FULL
        self._streams[stream] = timestamp
        self.newest_accepted_ticks = max(self.newest_accepted_ticks, timestamp)
        return SignatureVerdict.ACCEPTED

    def _evict_silent(self, now: int) -> bool:
        """Drop the stream with the oldest timestamp if it is more than the skew behind `now`."""
        oldest = min(self._streams, key=self._streams.__getitem__)
        if self._streams[oldest] + self.skew_ticks >= now:
            return False
        del self._streams[oldest]
        self.evicted += 1
        return True


def _accept_unsigned(_mav: Any, _msg_id: int) -> bool:
    return True


def _refuse_unsigned(_mav: Any, _msg_id: int) -> bool:
    return False


def configure_connection(
    conn: Any,
    signing: LinkSigning,
    *,
    initial_timestamp: int | None = None,
    max_streams: int = MAX_SIGNING_STREAMS,
    on_verdict: Callable[[SignatureVerdict], None] | None = None,
) -> SignatureVerifier:
    """Set up MAVLink 2 signing on a pymavlink connection (`mavutil.mavfile`); returns the
    `SignatureVerifier` that now judges its inbound signatures (`on_verdict` hears each verdict).

    pymavlink asks `allow_unsigned_callback` about every message that is unsigned *or* fails
    the signature check, so with `require=False` a wrongly signed message is taken like an
    unsigned one (it changes no signing state either way); with `require=True` both are
    rejected (returned as BAD_DATA "Invalid signature", counted in `conn.mav.signing.reject_count`).
    """
    if not 0 <= signing.link_id <= 255:
        raise ValueError(f"signing link_id must be 0..255, got {signing.link_id}")
    conn.setup_signing(
        signing.key.secret,
        sign_outgoing=True,
        allow_unsigned_callback=_refuse_unsigned if signing.require else _accept_unsigned,
        initial_timestamp=signing_timestamp() if initial_timestamp is None else initial_timestamp,
        link_id=signing.link_id,
    )
    verifier = SignatureVerifier(signing.key, max_streams=max_streams)
    install_verifier(conn.mav, verifier, on_verdict=on_verdict)
    return verifier


def install_verifier(
    mav: Any, verifier: SignatureVerifier, *, on_verdict: Callable[[SignatureVerdict], None] | None = None
) -> None:
    """Make pymavlink's parser `mav` (a dialect's `MAVLink`) ask `verifier` about signatures.

    pymavlink's `decode` calls `self.check_signature(msgbuf, srcSystem, srcComponent)` for every
    signed frame once its CRC checks out, and treats False as a failed signature; an attribute
    on the instance takes the place of the class's method. Refused loudly if this pymavlink has
    no such method, rather than leaving its jammable check silently in place.
    """
    if not callable(getattr(type(mav), "check_signature", None)):
        raise TypeError(f"{type(mav).__name__} has no check_signature to replace: pymavlink changed")

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        verdict = verifier.check(msgbuf, src_system, src_component)
        if on_verdict is not None:
            on_verdict(verdict)
        return verdict is SignatureVerdict.ACCEPTED

    mav.check_signature = check_signature


def link_signing_from_plan(plan: MissionPlan) -> LinkSigning | None:
    """The `LinkSigning` of a resolved mission (`MissionPlan`), or None when it signs nothing."""
    key_hex = plan.signing_key_hex
    if key_hex is None:
        return None
    return LinkSigning(key=SigningKey(bytes.fromhex(key_hex)), require=bool(plan.signing_required))
