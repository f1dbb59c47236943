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
old timestamp, which is pymavlink's replay protection per (link id, system, component) stream)
are rejected when signing is required, accepted when it is not. Timestamps count 10 us units
since 2015-01-01 00:00:00 UTC, from the wall clock, as the MAVLink signing spec asks; pymavlink
then advances it by one per message sent and to the newest timestamp it has accepted.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bridge.errors import ConfigError

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

#: A MAVLink 2 signing secret is 32 bytes.
SIGNING_KEY_BYTES = 32
SIGNING_KEY_HEX_DIGITS = 2 * SIGNING_KEY_BYTES
#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_TICKS_PER_S = 100_000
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

    The content is checked before the permissions so that a malformed file says so first; in
    neither case is any of it echoed.
    """
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ConfigError(KEY_FILE_FIELD, f"key file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        # The decode error's message quotes a byte of the file: say only what kind it is.
        reason = exc.strerror if isinstance(exc, OSError) else "not ASCII text"
        raise ConfigError(KEY_FILE_FIELD, f"cannot read {path}: {reason}") from None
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


def _accept_unsigned(_mav: Any, _msg_id: int) -> bool:
    return True


def _refuse_unsigned(_mav: Any, _msg_id: int) -> bool:
    return False


def configure_connection(conn: Any, signing: LinkSigning, *, initial_timestamp: int | None = None) -> None:
    """Set up MAVLink 2 signing on a pymavlink connection (`mavutil.mavfile`).

    pymavlink asks `allow_unsigned_callback` about every message that is unsigned *or* fails
    the signature check, so with `require=False` a wrongly signed message is taken like an
    unsigned one; with `require=True` both are rejected (returned as BAD_DATA "Invalid
    signature", counted in `conn.mav.signing.reject_count`).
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


def link_signing_from_plan(plan: MissionPlan) -> LinkSigning | None:
    """The `LinkSigning` of a resolved mission (`MissionPlan`), or None when it signs nothing."""
    key_hex = plan.signing_key_hex
    if key_hex is None:
        return None
    return LinkSigning(key=SigningKey(bytes.fromhex(key_hex)), require=bool(plan.signing_required))
